"""The bundle cache: the same folder, unchanged, loads once; any change to what it holds is verified again."""

import dataclasses
import os
import shutil

import pytest

from depthfix import bundlecache
from depthfix.bundle import REFERENCE_FILE, load_bundle
from depthfix.errors import DepthfixError
from depthfix.limits import DEFAULT_LIMITS


@pytest.fixture
def bundle_copy(vertical_cylinders_bundle, tmp_path):
    dst = tmp_path / "vc"
    shutil.copytree(vertical_cylinders_bundle, dst)
    bundlecache.clear()
    return dst


def test_an_unchanged_bundle_loads_once(bundle_copy):
    a = load_bundle(bundle_copy)
    assert load_bundle(bundle_copy) is a
    assert load_bundle(bundle_copy / "fixture.json") is a  # the same folder named by its fixture.json
    link = bundle_copy.parent / "link"
    link.symlink_to(bundle_copy)
    assert load_bundle(link) is a  # and through a link to it
    mesh = a.reference
    assert load_bundle(bundle_copy).reference is mesh  # what the bundle built is kept with it


def test_unverified_and_other_limits_are_loaded_anew(bundle_copy):
    a = load_bundle(bundle_copy)
    assert load_bundle(bundle_copy, verify=False) is not a
    other = dataclasses.replace(DEFAULT_LIMITS, max_ply_vertices=DEFAULT_LIMITS.max_ply_vertices + 1)
    b = load_bundle(bundle_copy, limits=other)
    assert b is not a and b.limits == other
    assert load_bundle(bundle_copy) is a


@pytest.mark.parametrize("how", ["same size, new bytes", "appended"])
def test_an_edited_file_is_refused_after_a_cached_load(bundle_copy, how):
    load_bundle(bundle_copy)
    ref = bundle_copy / REFERENCE_FILE
    data = bytearray(ref.read_bytes())
    if how == "appended":
        data += b"\0"
    else:
        data[-1] ^= 0xFF
    st = os.stat(ref)
    ref.write_bytes(bytes(data))
    os.utime(ref, ns=(st.st_atime_ns, st.st_mtime_ns + 1))  # at least one tick later, as any real edit is
    with pytest.raises(DepthfixError, match=r"does not match fixture\.json"):
        load_bundle(bundle_copy)


@pytest.mark.parametrize("how", ["touched", "replaced by a copy"])
def test_a_file_touched_or_replaced_unchanged_is_verified_again_and_accepted(bundle_copy, how):
    a = load_bundle(bundle_copy)
    ref = bundle_copy / REFERENCE_FILE
    if how == "touched":
        st = os.stat(ref)
        os.utime(ref, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    else:
        tmp = ref.with_suffix(".tmp")
        shutil.copyfile(ref, tmp)
        os.replace(tmp, ref)  # a new inode
    b = load_bundle(bundle_copy)
    assert b is not a and b.meta == a.meta
    assert load_bundle(bundle_copy) is b


def test_a_new_fixture_json_is_read(bundle_copy, spheres_bundle):
    a = load_bundle(bundle_copy)
    shutil.rmtree(bundle_copy)
    shutil.copytree(spheres_bundle, bundle_copy)  # another bundle at the same path
    b = load_bundle(bundle_copy)
    assert (a.name, b.name) == ("vertical-cylinders", "spheres")


def test_at_most_cache_size_bundles_are_kept(vertical_cylinders_bundle, tmp_path):
    bundlecache.clear()
    copies = []
    for k in range(bundlecache.CACHE_SIZE + 1):
        dst = tmp_path / f"b{k}"
        shutil.copytree(vertical_cylinders_bundle, dst)
        copies.append((dst, load_bundle(dst)))
    assert load_bundle(copies[-1][0]) is copies[-1][1]
    assert load_bundle(copies[0][0]) is not copies[0][1]  # the least recently used was dropped
