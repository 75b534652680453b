"""As-built files and reference scans through depthfix evaluate and evaluate-batch."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from depthfix.bundle import load_bundle
from depthfix.cli import main
from depthfix.errors import DepthfixError
from depthfix.evaluator import EvaluateOptions, evaluate
from depthfix.evaluator.references.loading import check_reference_options, reference_paths, split_entry
from depthfix.evaluator.references.scan import printed_part_labels

SIZE_MM = 0.03  # issue 10's size acceptance, here against the caliper values
FLOOR_MM = 0.03  # the RMSE of a noise-free capture against its own geometry: 0.1 mm depth steps, 0.1 / sqrt(12)
POSE_MM = 1e-3  # the scan registered where the print is: its datum (the plate) is nominal


def _feature(data, label):
    return next(f for f in data["metrics"]["features"] if f["label"] == label)


@pytest.fixture(scope="module")
def built_spheres(off_nominal_bundles, tmp_path_factory):
    """``(capture of the off-nominal spheres, its caliper file, a scan of its printed part)``."""
    from depthfix.simulator.pipeline import simulate

    root = tmp_path_factory.mktemp("built-spheres")
    bundle = load_bundle(off_nominal_bundles["spheres"])
    simulate(bundle, root / "capture", noise="none", seed=1)
    diameters = bundle.meta["parameters"]["diameters_mm"]
    caliper = root / "caliper.toml"
    caliper.write_text('fixture = "spheres"\ninstrument = "caliper"\n' + "".join(
        f"[features.sphere-d{d - 0.2:g}]\ndiameter_mm = {d:g}\n" for d in diameters), encoding="utf-8")
    sel = np.isin(bundle.face_labels, printed_part_labels(bundle))
    part = bundle.reference.submesh([np.flatnonzero(sel)], append=True, repair=False)
    part.merge_vertices()  # a scan is one closed surface, not split at label seams
    scan = root / "scan.stl"
    part.export(scan)
    return root / "capture", caliper, scan


@pytest.mark.slow
def test_caliper_values_replace_the_nominal_sizes(built_spheres, spheres_bundle, tmp_path):
    capture, caliper, _ = built_spheres
    nominal = evaluate(capture, spheres_bundle).data
    assert main(["evaluate", str(capture), "--fixture", str(spheres_bundle), "--as-built", str(caliper),
                 "--out", str(tmp_path / "out")]) == 0
    built = json.loads((tmp_path / "out" / "result.json").read_text(encoding="utf-8"))
    for d in (38, 28, 20, 14, 10):
        label = f"sphere-d{d}"
        fn, fb = _feature(nominal, label)["fit"], _feature(built, label)["fit"]
        np.testing.assert_allclose(fn["size_error_mm"], 0.2, atol=SIZE_MM)
        np.testing.assert_allclose(fb["size_error_mm"], 0.0, atol=SIZE_MM)
        np.testing.assert_allclose(fn["size_error_mm"] - fb["size_error_mm"], 0.2, atol=1e-9)  # the same fit
        assert fb["reference"]["sources"] == {"diameter_mm": "as-built", "center_mm": "nominal"}
        assert fb["reference"]["diameter_mm"] == d + 0.2
    assert built["references"]["as_built"]["instrument"] == "caliper"
    assert built["inputs"]["as-built"]["sha256"] == built["references"]["as_built"]["sha256"]
    assert built["parameters"]["as_built"] == [str(caliper)]
    np.testing.assert_allclose(built["metrics"]["totals"]["rmse_mm"], nominal["metrics"]["totals"]["rmse_mm"])


@pytest.mark.slow
def test_a_scan_of_the_print_becomes_the_reference(built_spheres, spheres_bundle):
    capture, _, scan = built_spheres
    nominal = evaluate(capture, spheres_bundle)
    scanned = evaluate(capture, spheres_bundle, EvaluateOptions(reference=(str(scan),)))
    refs = scanned.data["references"]
    print(f"rmse against the nominal {nominal.totals['rmse_mm']:.4f} mm, against the scan "
          f"{scanned.totals['rmse_mm']:.4f} mm; scan residual {refs['scan']['residual_rms_mm']:.4f} mm RMS")
    assert refs["distances"].startswith("the reference scan") and refs["scan"]["sha256"]
    assert scanned.data["inputs"]["reference-scan"]["sha256"] == refs["scan"]["sha256"]
    # the scan is the print's mesh in the fixture frame: registered on its plate, it stays there, however far
    # its spheres are from the drawing (the whole part's ICP moved it 0.06 mm and the RMSE to 0.049 mm)
    np.testing.assert_allclose(refs["scan"]["transform"], np.eye(4), atol=POSE_MM)
    assert refs["scan"]["datum_rms_mm"] < 1e-3 < refs["scan"]["residual_rms_mm"]
    assert scanned.totals["rmse_mm"] < FLOOR_MM < nominal.totals["rmse_mm"]
    # the spheres' 0.1 mm of radius is the print's, which the scan holds: their points sit on it
    for d in (38, 28):
        assert abs(_feature(scanned.data, f"sphere-d{d}")["bias_mm"]) < 0.01
        assert _feature(nominal.data, f"sphere-d{d}")["bias_mm"] > 0.08
    # the fits still compare with the drawing unless an as-built file says otherwise
    np.testing.assert_allclose(_feature(scanned.data, "sphere-d38")["fit"]["size_error_mm"], 0.2, atol=SIZE_MM)


def test_a_scan_that_does_not_register_is_refused_with_its_residual(vertical_cylinders_bundle, spheres_bundle,
                                                                    tmp_path):
    """The spheres' plate given as a scan of the cylinders: ICP against the cylinders' 4k faces (the other way
    round, against the spheres' 140k, took 12-18 s of the suite for the same refusal)."""
    b = load_bundle(spheres_bundle)
    sel = np.isin(b.face_labels, printed_part_labels(b))
    part = b.reference.submesh([np.flatnonzero(sel)], append=True, repair=False)
    part.merge_vertices()
    wrong = tmp_path / "spheres.stl"
    part.export(wrong)
    from depthfix.simulator.pipeline import render_capture

    with pytest.raises(DepthfixError, match=r"does not register to fixture 'vertical-cylinders': residual RMS "
                                            r"[0-9.]+ mm after ICP exceeds"):
        evaluate(render_capture(load_bundle(vertical_cylinders_bundle), noise="none", seed=1),
                 vertical_cylinders_bundle, EvaluateOptions(reference=(str(wrong),)))


def test_a_missing_scan_is_one_error_line_and_writes_nothing(vertical_cylinders_bundle, tmp_path, capsys,
                                                              capture_dir):
    cap = capture_dir("vertical-cylinders")
    rc = main(["evaluate", str(cap), "--fixture", str(vertical_cylinders_bundle), "--reference",
               str(tmp_path / "missing.stl"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: reference scan") and "not found" in err
    assert not (tmp_path / "out").exists()


def test_an_as_built_file_naming_features_the_bundle_lacks_is_one_error_line(capture_dir, vertical_cylinders_bundle,
                                                                              tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[features.sphere-d38]\ndiameter_mm = 38.1\n", encoding="utf-8")
    rc = main(["evaluate", str(capture_dir("vertical-cylinders")), "--fixture", str(vertical_cylinders_bundle),
               "--as-built", str(bad), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: as-built file") and "'sphere-d38' that fixture 'vertical-cylinders'" \
        " lacks" in err
    assert "cyl-r1, cyl-r2, cyl-r3, cyl-r4, cyl-r5, cyl-r6" in err  # the labels that exist
    assert not (tmp_path / "out").exists() and "Traceback" not in err


def test_entries_apply_to_the_fixture_they_name(tmp_path):
    for name, text in (("spheres.toml", 'fixture = "spheres"\n'), ("any.toml", ""), ("plates.toml", "")):
        (tmp_path / name).write_text(text, encoding="utf-8")
    sph, anyf = str(tmp_path / "spheres.toml"), str(tmp_path / "any.toml")
    opt = EvaluateOptions(as_built=(sph, anyf, f"angled-plates={tmp_path / 'plates.toml'}"),
                          reference=(f"spheres={tmp_path / 's.stl'}",))
    assert reference_paths(opt, "spheres") == (Path(sph), tmp_path / "s.stl")  # named wins over unnamed
    assert reference_paths(opt, "angled-plates") == (tmp_path / "plates.toml", None)
    assert reference_paths(opt, "vertical-cylinders") == (Path(anyf), None)
    check_reference_options(opt, ["spheres", "angled-plates"])
    with pytest.raises(DepthfixError, match="is for fixture 'angled-plates', which is not here"):
        check_reference_options(opt, ["spheres", "vertical-cylinders"])
    with pytest.raises(DepthfixError, match="--as-built is given 2 times for fixture 'spheres'"):
        reference_paths(EvaluateOptions(as_built=(anyf, anyf)), "spheres")
    assert split_entry(str(tmp_path / "any.toml")) == (None, tmp_path / "any.toml")
    assert EvaluateOptions(as_built=sph).as_built == (sph,)  # one path is a one-entry tuple
    with pytest.raises(Exception, match="as_built"):
        EvaluateOptions(as_built=(3,))


@pytest.mark.slow
def test_a_batch_applies_each_file_to_its_fixture_and_reruns_when_it_changes(small_campaign, tmp_path):
    from depthfix.campaign.batch import BatchOptions, evaluate_batch

    src, fixtures = small_campaign
    root = tmp_path / "campaign"
    shutil.copytree(src, root)
    angle = tmp_path / "plates.toml"
    angle.write_text('fixture = "angled-plates"\n[features."plate+45"]\nangle_deg = 45.4\n', encoding="utf-8")
    out = tmp_path / "results"
    opts = BatchOptions(workers=1, progress=False, evaluate=EvaluateOptions(as_built=(str(angle),)))
    assert evaluate_batch(root, fixtures, out, opts).count("ok") == 4
    plates = json.loads((out / "D415/angled-plates/000/result.json").read_text(encoding="utf-8"))
    cyl = json.loads((out / "D415/vertical-cylinders/000/result.json").read_text(encoding="utf-8"))
    assert "as-built" in plates["inputs"] and "as-built" not in cyl["inputs"]
    assert cyl["references"]["as_built"] is None
    fit = _feature(plates, "plate+45")["fit"]
    assert fit["reference"]["sources"]["angle_deg"] == "as-built"
    np.testing.assert_allclose(fit["measured"]["angle_deg"] - fit["angle_error_deg"], 45.4, atol=1e-9)
    assert evaluate_batch(root, fixtures, out, opts).count("skipped") == 4
    angle.write_text('fixture = "angled-plates"\n[features."plate+45"]\nangle_deg = 45.2\n', encoding="utf-8")
    again = evaluate_batch(root, fixtures, out, opts)
    assert (again.count("ok"), again.count("skipped")) == (2, 2)  # only the plates' results use the file
    # a bad file stops the batch before it writes anything
    angle.write_text('fixture = "angled-plates"\n[features.plate-99]\nangle_deg = 1\n', encoding="utf-8")
    with pytest.raises(DepthfixError, match="plate-99"):
        evaluate_batch(root, fixtures, tmp_path / "fresh", opts)
    assert not (tmp_path / "fresh").exists()
