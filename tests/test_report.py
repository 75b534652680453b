"""HTML reports in a real browser: headless Chromium driven over the DevTools protocol.

Chromium comes from Debian (`apt-get install chromium`, done by .ci/run). Without it the
browser tests skip locally and fail in CI (CI=true).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest

from depthfix.campaign.batch import BatchOptions, evaluate_batch
from depthfix.campaign.comparison import format_value
from depthfix.campaign.report import ReportOptions, write_report
from depthfix.errors import DepthfixError
from depthfix.evaluator.errorsply import read_errors_ply

WAIT_S = 60.0  # bound of the browser round trips, not a timed assertion
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--remote-debugging-port=0", "--remote-allow-origins=*"]

PAGE_STATE = """(async () => {
  const imgs = [...document.images];
  const decoded = await Promise.all(imgs.map(i => i.decode().then(() => true, () => false)));
  const cells = [...document.querySelectorAll('td[data-key], td[data-median]')].map(td => ({
    table: td.closest('table').id || td.closest('table').className, key: td.dataset.key || null,
    value: td.dataset.value || null, median: td.dataset.median || null, column: td.dataset.column || null,
    row: [...td.parentElement.children].slice(0, 3).map(c => c.textContent), text: td.textContent}));
  return JSON.stringify({images: imgs.map((i, k) => ({w: i.naturalWidth, h: i.naturalHeight, ok: decoded[k],
                         src: i.src.slice(0, 22)})), cells, verdict: document.getElementById('verdict')?.textContent,
                         title: document.title});
})()"""


def _chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is not installed; .ci/run installs it with apt-get install chromium")
        pytest.skip("chromium is not installed (apt-get install chromium); the browser test needs it")
    return path


class Browser:
    """A headless Chromium and one page, over the DevTools protocol."""

    def __init__(self, exe: str, profile: Path) -> None:
        import websocket

        self.proc = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, encoding="utf-8",
                                     errors="replace")
        port = None
        deadline = time.monotonic() + WAIT_S
        assert self.proc.stderr is not None
        while port is None and time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line and self.proc.poll() is not None:
                raise RuntimeError("chromium exited")
            m = re.search(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/", line)
            port = int(m.group(1)) if m else None
        assert port, "chromium did not open its DevTools port"
        targets = []
        while not targets and time.monotonic() < deadline:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                targets = [t for t in json.load(r) if t.get("type") == "page"]
            time.sleep(0.05)
        self.ws = websocket.create_connection(targets[0]["webSocketDebuggerUrl"], timeout=WAIT_S,
                                              suppress_origin=True)
        self.next_id = 0
        self.events: list[dict] = []
        for method in ("Runtime.enable", "Log.enable", "Page.enable"):
            self.call(method)

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        msg_id = self.next_id
        self.ws.send(json.dumps({"id": msg_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == msg_id:
                assert "error" not in msg, msg
                return msg.get("result", {})
            self.events.append(msg)

    def open(self, path: Path) -> dict:
        self.events.clear()
        self.call("Page.navigate", url=path.resolve().as_uri())
        deadline = time.monotonic() + WAIT_S
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            assert time.monotonic() < deadline, "the page did not load"
            self.events.append(json.loads(self.ws.recv()))
        res = self.call("Runtime.evaluate", expression=PAGE_STATE, awaitPromise=True, returnByValue=True)
        return json.loads(res["result"]["value"])

    def errors(self) -> list[str]:
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.exceptionThrown":
                out.append(str(p.get("exceptionDetails")))
            elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append(str(p.get("args")))
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append(str(p["entry"].get("text")))
        return out

    def close(self) -> None:
        self.ws.close()
        self.proc.kill()
        self.proc.communicate()


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory):
    b = Browser(_chromium(), tmp_path_factory.mktemp("chromium-profile"))
    yield b
    b.close()


@pytest.fixture(scope="module")
def results(small_campaign: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report") / "results"
    s = evaluate_batch(*small_campaign, out, BatchOptions(workers=1, progress=False))
    assert s.count("ok") == 4
    return out


def _check_page(page: dict, browser: Browser, min_images: int) -> None:
    assert browser.errors() == []
    assert len(page["images"]) >= min_images
    for img in page["images"]:
        assert img["ok"] and img["w"] > 0 and img["h"] > 0 and img["src"].startswith("data:image/png;base64")


@pytest.mark.slow
def test_capture_report_in_browser(results: Path, browser: Browser, tmp_path: Path) -> None:
    folder = results / "D415" / "vertical-cylinders" / "000"
    data = json.loads((folder / "result.json").read_text(encoding="utf-8"))
    totals = data["metrics"]["totals"]
    opts = ReportOptions(max_rmse_mm=2 * totals["rmse_mm"], min_density_px_per_mm2=2 * totals["density_px_per_mm2"])
    path = write_report(folder, tmp_path / "capture.html", opts)
    assert b"http" not in path.read_bytes().replace(b'lang="en"', b"")  # nothing to fetch
    page = browser.open(path)
    _check_page(page, browser, min_images=4)
    assert page["verdict"].strip() == "verdict: fail"  # density below twice itself
    cells = [c for c in page["cells"] if c["table"] == "totals"]
    assert {c["key"] for c in cells} >= {"rmse_mm", "bias_mm", "density_px_per_mm2", "completeness", "points"}
    for c in cells:
        assert float(c["value"]) == totals[c["key"]], c
        assert c["text"] == (str(totals[c["key"]]) if isinstance(totals[c["key"]], int)
                             else format_value(totals[c["key"]])), c
    feats = {f["label"]: f for f in data["metrics"]["features"]}
    fcells = [c for c in page["cells"] if c["table"] == "features"]
    assert {c["row"][0] for c in fcells} == set(feats) and len(feats) == 6
    for c in fcells:
        assert float(c["value"]) == feats[c["row"][0]][c["key"]], c


@pytest.mark.slow
def test_campaign_report_in_browser(results: Path, browser: Browser, tmp_path: Path) -> None:
    path = write_report(results, tmp_path / "campaign.html", ReportOptions(max_rmse_mm=1.0))
    page = browser.open(path)
    _check_page(page, browser, min_images=4)
    values: dict[tuple[str, str, str], list[float]] = {}
    for f in results.glob("*/*/*/result.json"):
        d = json.loads(f.read_text(encoding="utf-8"))
        g = d["campaign"]["groups"]
        for metric in ("rmse_mm", "density_px_per_mm2"):
            values.setdefault((g["fixture"], metric, g["camera"]), []).append(d["metrics"]["totals"][metric])
    medians = [c for c in page["cells"] if c["median"] is not None and "feature" not in c["row"][1]
               and c["row"][1].split(" ")[0] in ("rmse_mm", "density_px_per_mm2")]
    assert len(medians) == 4  # 2 fixtures x 2 metrics x 1 camera
    for c in medians:
        fixture, metric = c["row"][0], c["row"][1].split(" ")[0]
        expected = float(np.median(values[(fixture, metric, c["column"])]))
        np.testing.assert_allclose(float(c["median"]), expected, rtol=0, atol=1e-12)
        assert c["text"] == format_value(expected)
    captured = [c for c in page["cells"] if c["table"] == "captures" and c["key"] == "rmse_mm"]
    assert sorted(float(c["value"]) for c in captured) == sorted(v for k, vs in values.items()
                                                                 if k[1] == "rmse_mm" for v in vs)


def test_report_refuses(results: Path, tmp_path: Path) -> None:
    target = tmp_path / "r.html"
    target.write_text("keep", encoding="utf-8")
    with pytest.raises(DepthfixError, match="already exists"):
        write_report(results, target)
    assert target.read_text(encoding="utf-8") == "keep"
    with pytest.raises(DepthfixError, match="max_rmse_mm = -1 must be between 0 and"):
        ReportOptions(max_rmse_mm=-1.0)
    moved = tmp_path / "moved"
    shutil.copytree(results / "D415" / "angled-plates" / "000", moved)
    data = json.loads((moved / "result.json").read_text(encoding="utf-8"))
    data["inputs"]["color.png"]["path"] = str(tmp_path / "gone" / "color.png")
    (moved / "result.json").write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(DepthfixError, match="pass --capture DIR"):
        write_report(moved, tmp_path / "x.html")


# --- never written over an input ------------------------------------------------------------------------------


def test_report_is_never_written_over_what_it_reads(results: Path, small_campaign, tmp_path: Path) -> None:
    folder = results / "D415" / "vertical-cylinders" / "000"
    capture = small_campaign[0] / "D415" / "vertical-cylinders" / "000"
    bundle = small_campaign[1] / "vertical-cylinders"
    guarded = [folder / "errors.ply", folder / "result.json", capture / "color.png", capture / "intrinsics.json"]
    before = {p: p.read_bytes() for p in guarded}
    for target in guarded:
        with pytest.raises(DepthfixError, match="would destroy the input"):
            write_report(folder, target, force=True)
    with pytest.raises(DepthfixError, match="lies inside the input folder"):
        write_report(folder, bundle / "report.html", force=True)
    other = results / "D415" / "angled-plates" / "001"
    campaign_inputs = [other / "result.json", other / "errors.ply", other / ".depthfix.json", results / "campaign.json"]
    before.update({p: p.read_bytes() for p in campaign_inputs})
    for target in campaign_inputs:
        with pytest.raises(DepthfixError, match="would destroy the input"):
            write_report(results, target, force=True)
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "report", str(results), "--out",
                        str(other / "result.json"), "--force"], capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 2 and p.stderr.startswith("error: the output") and "Traceback" not in p.stderr
    assert {p: p.read_bytes() for p in before} == before
    # a file that is no input is replaced with --force, leaving nothing behind
    target = tmp_path / "old.html"
    target.write_text("an old report", encoding="utf-8")
    write_report(results, target, force=True)
    assert target.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert [p.name for p in tmp_path.iterdir()] == ["old.html"]


# --- the histogram and the error map say what they show --------------------------------------------------------


@pytest.mark.parametrize("outliers", [0, 12])  # 12 of 4012 lie within the top 0.5 %
def test_histogram_counts_the_points_it_does_not_draw(rng, outliers: int) -> None:
    from depthfix.campaign.figures import HISTOGRAM_PERCENTILE, histogram

    e = np.concatenate([rng.normal(0.1, 0.3, 4000), rng.choice([-6.0, 9.0], outliers), [np.nan]])
    h = histogram(e)
    finite = e[np.isfinite(e)]
    lim = np.percentile(np.abs(finite), HISTOGRAM_PERCENTILE)  # the oracle: numpy on the raw values
    np.testing.assert_allclose(h.limit_mm, lim, rtol=0, atol=0)
    assert (h.below, h.above) == (int((finite < -lim).sum()), int((finite > lim).sum()))
    assert h.clipped >= outliers and int(h.counts.sum()) == len(finite) - h.clipped
    np.testing.assert_allclose(h.edges_mm[[0, -1]], [-lim, lim], rtol=0, atol=0)
    # the end bins hold only what lies in them, not the outliers piled up
    end_oracle = np.histogram(finite[np.abs(finite) <= lim], bins=len(h.counts), range=(-lim, lim))[0]
    np.testing.assert_array_equal(h.counts, end_oracle)
    assert (f"{h.clipped} of {len(finite)} points" in h.note()) if h.clipped else h.note() == ""


class _Tables(HTMLParser):
    """Header cells per table id, and the attributes of elements with an id."""

    def __init__(self) -> None:
        super().__init__()
        self.heads: dict[str, list[str]] = {}
        self.ids: dict[str, dict[str, str]] = {}
        self.text: dict[str, str] = {}
        self._table = self._th = self._id = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids[a["id"]] = a
            self._id = a["id"]
            self.text.setdefault(self._id, "")
        if tag == "table":
            self._table = a.get("id")
            self.heads[self._table] = []
        self._th = tag == "th" and self._table is not None

    def handle_endtag(self, tag):
        if tag == "thead":
            self._table = None
        if tag in ("p", "table"):
            self._id = None

    def handle_data(self, data):
        if self._th and self._table is not None:
            self.heads[self._table].append(data)
            self._th = False
        if self._id:
            self.text[self._id] += data


def _parse(path: Path) -> _Tables:
    t = _Tables()
    t.feed(path.read_text(encoding="utf-8"))
    return t


@pytest.mark.slow
def test_report_scales_and_columns(results: Path, tmp_path: Path) -> None:
    from depthfix.campaign.figures import ERROR_MAP_LIMIT_MM, HISTOGRAM_PERCENTILE

    folder = results / "D415" / "angled-plates" / "000"
    plain = _parse(write_report(folder, tmp_path / "plain.html"))
    assert plain.heads["totals"] == ["metric", "value", "unit"]  # no tolerance given: no tolerance or verdict column
    judged = _parse(write_report(folder, tmp_path / "judged.html", ReportOptions(max_rmse_mm=5.0)))
    assert judged.heads["totals"] == ["metric", "value", "unit", "tolerance", "verdict"]
    # the histogram's left-out points, against numpy on errors.ply
    e = read_errors_ply(folder / "errors.ply")["scalar_signed_error_mm"].astype(float)
    lim = np.percentile(np.abs(e), HISTOGRAM_PERCENTILE)
    clipped = int((np.abs(e) > lim).sum())
    assert clipped > 0 and plain.ids["histogram-span"]["data-clipped"] == str(clipped)
    assert f"{clipped} points lie beyond it and are not drawn" in plain.text["histogram-span"]
    # the error map saturates where errors.ply's colours do, as its header says
    header = (folder / "errors.ply").read_bytes().split(b"end_header")[0].decode("ascii")
    ply_limit = float(re.search(r"saturating at \+-([0-9.]+) mm", header).group(1))
    assert ply_limit == ERROR_MAP_LIMIT_MM and f"saturates at ±{ply_limit:g} mm" in plain.text["map-scale"]
    camp = _parse(write_report(results, tmp_path / "campaign.html"))
    assert "verdict" not in camp.heads["captures"]
    camp = _parse(write_report(results, tmp_path / "campaign-judged.html", ReportOptions(min_density_px_per_mm2=1)))
    assert "verdict" in camp.heads["captures"]


# --- malformed results ------------------------------------------------------------------------------------------


def _mutate(data: dict, key: str, value) -> None:
    *path, last = key.split(".")
    for k in path:
        data = data[int(k)] if isinstance(data, list) else data[k]
    if isinstance(data, list):
        data[int(last)] = value
    else:
        data[last] = value


@pytest.mark.parametrize(("key", "value", "message"), [
    ("metrics.features", "six cylinders", "metrics.features must be a list"),
    ("metrics.features.0.rmse_mm", "0.4", r"metrics.features\[0\].rmse_mm must be a number or null"),
    ("metrics.features.1", 7, r"metrics.features\[1\] must be an object with a label"),
    ("metrics.totals.rmse_mm", [0.4], "metrics.totals.rmse_mm must be a number or null"),
    ("registration.pose.R_camera_from_fixture", "identity", "registration.pose: R_camera_from_fixture"),
    ("registration.corners.0.corner", 7, r"registration.corners\[0\] must hold an id, a corner 0 to 3"),
])
def test_a_malformed_result_is_one_error(results: Path, tmp_path: Path, key: str, value, message: str) -> None:
    folder = tmp_path / "r" / "D415" / "vertical-cylinders" / "000"
    shutil.copytree(results / "D415" / "vertical-cylinders" / "000", folder)
    data = json.loads((folder / "result.json").read_text(encoding="utf-8"))
    _mutate(data, key, value)
    (folder / "result.json").write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(DepthfixError, match=message):
        write_report(folder, tmp_path / "one.html")
    if key.startswith("metrics"):  # the campaign report and the comparison read the metrics too
        p = subprocess.run([sys.executable, "-m", "depthfix.cli", "report", str(tmp_path / "r"), "--out",
                            str(tmp_path / "all.html")], capture_output=True, encoding="utf-8", check=False)
        assert p.returncode == 2 and p.stderr.startswith("error: ") and "Traceback" not in p.stderr, p.stderr
        assert re.search(message, p.stderr)
    assert not (tmp_path / "one.html").exists() and not (tmp_path / "all.html").exists()


# --- every kind of capture ----------------------------------------------------------------------------------------


def _evaluated(capture: Path, bundle: Path, out: Path) -> Path:
    from depthfix.evaluator import evaluate, load, write_result

    inputs = load(capture, bundle)
    write_result(evaluate(inputs.capture, inputs.bundle, files=inputs.files), out)
    return out


def _sequence_of(capture: Path, folder: Path) -> None:
    from depthfix.atomic import atomic_directory
    from depthfix.camera import load_intrinsics
    from depthfix.images import read_image_file
    from depthfix.sequence import CaptureInfo, Frame, SequenceWriter

    k = load_intrinsics(capture / "intrinsics.json")
    color, depth = read_image_file(capture / "color.png", depth=8), read_image_file(capture / "depth.png", depth=16)
    with atomic_directory(folder) as tmp:
        w = SequenceWriter(tmp, k, CaptureInfo(source={"kind": "test"}))
        w.add(Frame(np.zeros_like(color), depth, index=0))  # a frame that is not evaluated: blank
        w.add(Frame(color, depth, index=1))
        w.close()


def _published_of(capture: Path, folder: Path) -> None:
    from depthfix.capture import read_capture

    cap = read_capture(capture)
    pts = (cap.points() * 1e-3).astype("<f4")
    folder.mkdir()
    shutil.copy(capture / "color.png", folder / "1.png")
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pts)}\nproperty float x\nproperty float y\n" \
             "property float z\nend_header\n"
    (folder / "1.ply").write_bytes(header.encode("ascii") + pts.tobytes())
    k = cap.intrinsics
    (folder / "camera_matrix.json").write_text(json.dumps({"fx": k.fx, "fy": k.fy, "ppx": k.ppx, "ppy": k.ppy}),
                                               encoding="utf-8")


@pytest.mark.slow
def test_report_reads_the_image_of_every_capture_kind(small_campaign, tmp_path: Path) -> None:
    from depthfix.campaign.evidence import load_capture_report

    capture = small_campaign[0] / "D415" / "vertical-cylinders" / "001"
    bundle = small_campaign[1] / "vertical-cylinders"
    _sequence_of(capture, tmp_path / "seq")
    _published_of(capture, tmp_path / "pub")
    truth = cv2.cvtColor(cv2.imdecode(np.fromfile(capture / "color.png", np.uint8), cv2.IMREAD_COLOR),
                         cv2.COLOR_BGR2RGB)  # an independent reader of the image
    from depthfix.evaluator import evaluate, load, write_result

    seq = load(tmp_path / "seq", bundle, frame=1)
    write_result(evaluate(seq.capture, seq.bundle, files=seq.files), tmp_path / "r-seq")
    _evaluated(tmp_path / "pub", bundle, tmp_path / "r-pub")
    for result, where in (("r-seq", tmp_path / "seq"), ("r-pub", tmp_path / "pub")):
        r = load_capture_report(tmp_path / result)
        assert r.capture == where
        np.testing.assert_array_equal(r.color, truth)
        assert r.intrinsics.width == truth.shape[1]
        assert write_report(tmp_path / result, tmp_path / f"{result}.html").stat().st_size > 10_000
    moved = tmp_path / "moved"
    shutil.move(tmp_path / "seq", moved)
    with pytest.raises(DepthfixError, match="pass --capture DIR"):
        load_capture_report(tmp_path / "r-seq")
    r = load_capture_report(tmp_path / "r-seq", capture=moved)  # frame 000001 found again in the moved folder
    np.testing.assert_array_equal(r.color, truth)


def test_the_report_header_names_the_camera(results: Path) -> None:
    """Issue 17: the header shows result.json's device and settings; a simulated capture names its preset."""
    import re

    from depthfix.campaign.comparison import CompareOptions, compare
    from depthfix.campaign.report import capture_report_html
    from depthfix.campaign.results import load_records

    folder = results / "D415" / "angled-plates" / "000"
    data = json.loads((folder / "result.json").read_text(encoding="utf-8"))
    truth = json.loads(Path(data["inputs"]["truth.json"]["path"]).read_text(encoding="utf-8"))  # the oracle
    page = capture_report_html(folder)
    device = re.search(r'<span id="device">(.*?)</span>', page).group(1)
    settings = re.search(r'<span id="settings">(.*?)</span>', page).group(1)
    assert device.startswith(f"camera <b>simulated {truth['camera']['name']}</b>")
    assert settings.startswith(f"settings: {truth['camera']['width']}x{truth['camera']['height']} at ")
    assert f"preset {truth['camera']['name']}," in settings
    c = compare(load_records(results), CompareOptions(by="device"))
    assert c.columns == (f"simulated {truth['camera']['name']}",)
