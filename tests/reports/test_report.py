"""`panicle report`: page, figures and tables from a hand-made run folder (no pipeline).

The run folder is written by ``conftest.py`` with the experiments' own table
writers from synthetic numbers, so the tests check the report against
``reports.stats`` and ``metrics.aggregate.mean_ci`` on exactly the inputs it
reads. Every number on the page carries ``data-key`` / ``data-value``; the
tests read them back.
"""

from __future__ import annotations

import html
import json
import math
import re
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.cli import main
from metrics.aggregate import mean_ci
from reports.stats import linear_fit, split_rmse

CHROMIUM = Path("/usr/bin/chromium")


# ------------------------------------------------------------------ reading the page


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.values: dict[str, str] = {}
        self.texts: dict[str, str] = {}
        self.srcs: list[str] = []
        self.hrefs: list[str] = []
        self.scripts = 0
        self._open: list[str | None] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "data-key" in a:
            self.values[a["data-key"]] = a.get("data-value", "")
        if tag in ("span", "td"):
            self._open.append(a.get("data-key"))
        if tag == "img":
            self.srcs.append(a["src"])
        if tag == "a" and "href" in a:
            self.hrefs.append(a["href"])
        if tag == "link" or (tag == "script" and "src" in a):
            self.scripts += 1  # a script or style sheet from another file: the page must inline its own

    def handle_endtag(self, tag):
        if tag in ("span", "td") and self._open:
            self._open.pop()

    def handle_data(self, data):
        if self._open and self._open[-1] and self._open[-1] not in self.texts:
            self.texts[self._open[-1]] = data


def read_page(path: Path) -> _Page:
    p = _Page()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def value(page: _Page, key: str) -> float:
    assert key in page.values, f"{key} not on the page (have {sorted(page.values)[:20]} ...)"
    v = page.values[key]
    return float(v) if v else math.nan


_PROBE = """<script>
window.addEventListener('load', function () { setTimeout(function () {
  var r = {images: [], resources: [], links: [], ids: [], canvas: null, errors: window.__probeErrors};
  for (const i of document.images) r.images.push([i.getAttribute('src'), i.naturalWidth]);
  r.resources = performance.getEntriesByType('resource').map(function (e) { return e.name; });
  for (const a of document.querySelectorAll('a[href]')) r.links.push(a.getAttribute('href'));
  r.ids = Array.from(document.querySelectorAll('[id]')).map(function (e) { return e.id; });
  var c = document.querySelector('.viewer3d canvas');
  if (c) {
    var count = function () {
      var d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data, n = 0, red = 0;
      for (var k = 0; k < d.length; k += 4) {
        if (d[k] !== 255 || d[k + 1] !== 255 || d[k + 2] !== 255) n++;
        if (d[k] === 214 && d[k + 1] === 39 && d[k + 2] === 40) red++;
      }
      return [n, red];
    };
    var before = count(), box = document.querySelector('.viewer3d input[name=sites]');
    if (box) box.click();
    var after = count();
    r.canvas = {w: c.width, h: c.height, nonblank: before[0], red_before: before[1], red_after: after[1]};
  }
  var p = document.createElement('pre'); p.id = 'probe'; p.textContent = JSON.stringify(r);
  document.body.appendChild(p);
}, 0); });
</script>"""
"""Appended to the page: after load, the images' widths, every resource the page fetched, its links and
ids, and the 3D viewer's canvas (pixels that are not the white background; the red seed-site pixels
before and after its "counted seed sites" box is clicked), as JSON in ``<pre id="probe">``."""

_ERRORS = (
    "<script>window.__probeErrors = []; window.addEventListener('error', function (e) "
    "{ window.__probeErrors.push(String(e.message)); });</script>"
)
"""Put first in ``<head>``: records every script error of the page."""


def browser_probe(out: Path, tmp: Path) -> dict:
    """What headless Chromium saw of ``out/index.html`` (:data:`_PROBE`), with the network cut off.

    The page is copied with the probe scripts; the browser gets a proxy that does not exist and a host
    resolver that finds nothing, so that a request to the network would fail (and still be listed).
    """
    probe = out / "_probe.html"
    text = (out / "index.html").read_text(encoding="utf-8")
    probe.write_text(
        text.replace("<head>", "<head>" + _ERRORS, 1).replace("</body>", _PROBE + "</body>"), encoding="utf-8"
    )
    try:
        res = subprocess.run(
            [
                str(CHROMIUM),
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--proxy-server=http://127.0.0.1:9",
                "--host-resolver-rules=MAP * ~NOTFOUND",
                f"--user-data-dir={tmp / 'chromium-profile'}",
                "--virtual-time-budget=10000",
                "--allow-file-access-from-files",
                "--dump-dom",
                probe.as_uri(),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        probe.unlink()
    m = re.search(r'<pre id="probe">(.*?)</pre>', res.stdout, re.S)
    assert m, f"chromium did not run the probe (rc {res.returncode}): {res.stderr[-500:]}"
    return json.loads(html.unescape(m.group(1)))


def check_images_in_chromium(out: Path, tmp: Path) -> list:
    """[(src, naturalWidth)] of every <img>, from headless Chromium (:func:`browser_probe`)."""
    return browser_probe(out, tmp)["images"]


# ------------------------------------------------------------------ tests


def test_files_written_and_page_is_self_contained(full_report):
    _, _, _, out = full_report
    page = read_page(out / "index.html")
    for stem in (
        "ablation",
        "noise_response",
        "count_fit",
        "count2d_vs_3d",
        "count2d_spread",
        "seed_patches",
        "cloud",
    ):
        assert (out / f"{stem}.png").stat().st_size > 1000
        assert (out / f"{stem}.svg").read_text().lstrip().startswith("<?xml")
        assert f"{stem}.png" in page.srcs
    for name in (
        "ablation_per_panicle.csv",
        "ablation_ci.csv",
        "noise_per_panicle.csv",
        "noise_ci.csv",
        "validation.csv",
        "count_fit.csv",
        "fits.csv",
        "count2d_vs_3d.csv",
        "count2d_views.csv",
        "count2d_spread.csv",
        "seed_patches.csv",
        "timing.csv",
    ):
        assert (out / name).is_file(), name
    assert page.scripts == 0
    for ref in page.srcs + [h for h in page.hrefs if not h.startswith("#")]:
        assert "://" not in ref and (out / ref).is_file(), ref
    text = (out / "index.html").read_text()
    assert "tiny" in text and "abc123" in text and "Not in this run" not in text


def _ground_truth(table: pd.DataFrame, made: dict) -> tuple[dict, dict, dict]:
    """GT count per panicle, and the visible and completed 3D count of variant ours."""
    gt = dict(zip(table["panicle_id"], table["gt_seed_count"].astype(float)))
    ours = {r["panicle"]: float(r["count"]) for r in made["rows"] if r["variant"] == "ours"}
    tot = {r["panicle"]: float(r["count_total"]) for r in made["rows"] if r["variant"] == "ours"}
    return gt, ours, tot


def test_numbers_match_reports_stats(full_report):
    """The count fits on the page are reports.stats' on the run's counts and panicles.csv."""
    _, table, made, out = full_report
    page = read_page(out / "index.html")
    gt, ours, tot = _ground_truth(table, made)
    wt = dict(zip(table["panicle_id"], table["gt_seed_weight_g"]))
    pids = sorted(ours)
    x, y, yw = [ours[p] for p in pids], [gt[p] for p in pids], [wt[p] for p in pids]

    f = linear_fit(x, y)
    assert value(page, "fit.count_3d_vs_gt.r2") == pytest.approx(f.r2, rel=1e-12)
    assert value(page, "fit.count_3d_vs_gt.slope") == pytest.approx(f.slope, rel=1e-12)
    assert value(page, "fit.count_3d_vs_gt.split_rmse") == pytest.approx(split_rmse(x, y), rel=1e-12)
    assert value(page, "count.r2") == pytest.approx(f.r2, rel=1e-12)
    assert page.texts["count.r2"] == f"{f.r2:.3f}"
    xt = [tot[p] for p in pids]
    ft = linear_fit(xt, y)
    assert value(page, "fit.count_3d_total_vs_gt.r2") == pytest.approx(ft.r2, rel=1e-12)
    assert value(page, "count.total.split_rmse") == pytest.approx(split_rmse(xt, y), rel=1e-12)
    # seed weight is fitted on the completed count
    assert value(page, "fit.count_3d_vs_weight.r2") == pytest.approx(linear_fit(xt, yw).r2, rel=1e-12)
    assert value(page, "weight.split_rmse") == pytest.approx(split_rmse(xt, yw), rel=1e-12)


def test_2d3d_numbers_match_reports_stats(full_report):
    """2D vs 3D: the fully visible panicles (all but q02), one view each from default_rng(0) in id order."""
    _, table, made, out = full_report
    page = read_page(out / "index.html")
    gt, ours, tot = _ground_truth(table, made)
    elig = [p for p in sorted(made["count2d"]) if made["count2d"][p]["all_fully_visible"]]
    assert "q02" not in elig and len(elig) == len(table) - 1
    rng = np.random.default_rng(0)
    picks = [int(rng.integers(4)) for _ in elig]
    c2 = [made["count2d"][p]["counts_90"][k] for p, k in zip(elig, picks)]
    g2 = [gt[p] for p in elig]
    assert value(page, "fit.count_2d_single_vs_gt.r2") == pytest.approx(linear_fit(c2, g2).r2, rel=1e-12)
    assert value(page, "count2d.single.split_rmse") == pytest.approx(split_rmse(c2, g2), rel=1e-12)
    assert value(page, "count2d.3d.r2") == pytest.approx(
        linear_fit([ours[p] for p in elig], g2).r2, rel=1e-12
    )
    assert value(page, "count2d.3d_total.r2") == pytest.approx(
        linear_fit([tot[p] for p in elig], g2).r2, rel=1e-12
    )
    assert value(page, "count2d.3d_total.split_rmse") == pytest.approx(
        split_rmse([tot[p] for p in elig], g2), rel=1e-12
    )
    allx = [c for p in elig for c in made["count2d"][p]["counts_90"]]
    ally = [gt[p] for p in elig for _ in range(4)]
    fa = linear_fit(allx, ally)
    assert value(page, "fit.count_2d_all_views_vs_gt.r2") == pytest.approx(fa.r2, rel=1e-12)
    ext = {p: [100 * fa.predict(c) / gt[p] for c in made["count2d"][p]["counts_90"]] for p in elig}
    spread = [max(v) - min(v) for v in ext.values()]
    assert value(page, "count2d.spread.median_pct") == pytest.approx(float(np.median(spread)), rel=1e-9)
    picked = pd.read_csv(out / "count2d_vs_3d.csv", dtype={"panicle": str})
    assert picked["view_pick"].tolist() == picks


def test_means_and_cis_match_mean_ci(full_report):
    """Ablation means and CIs over the six panicles; noise: trial means per panicle, then over panicles."""
    _, _, made, out = full_report
    page = read_page(out / "index.html")
    for v in dict.fromkeys(r["variant"] for r in made["rows"]):
        for m in ("ab_mse", "ab_ssim", "lovo_rel_ab_mse", "trans_mm_median"):
            ci = mean_ci([r[m] for r in made["rows"] if r["variant"] == v])
            assert value(page, f"variant.{v}.{m}.mean") == pytest.approx(ci.mean, rel=1e-12)
            assert value(page, f"variant.{v}.{m}.ci_low") == pytest.approx(ci.low, rel=1e-12)
            assert value(page, f"variant.{v}.{m}.ci_high") == pytest.approx(ci.high, rel=1e-12)

    nz = pd.DataFrame(made["noise"])
    for s in (0.0, 2.0, 8.0):
        for m in ("ab_ssim", "lovo_rel_ab_mse"):
            per = nz[nz["scale"] == s].groupby("panicle")[m].mean().to_numpy()
            ci = mean_ci(per)
            assert value(page, f"scale.{s:g}.{m}.mean") == pytest.approx(ci.mean, rel=1e-12)
            assert value(page, f"scale.{s:g}.{m}.ci_high") == pytest.approx(ci.high, rel=1e-12)


def test_validation_values_are_the_runs(full_report):
    """Validation: the run's Spearman values, unchanged."""
    tmp, _, _, out = full_report
    page = read_page(out / "index.html")
    val = pd.read_csv(tmp / "run" / "validation.csv")
    for r in val.itertuples():
        assert value(page, f"validation.{r.source}.{r.metric}.{r.against}") == pytest.approx(
            r.spearman, rel=1e-12, nan_ok=True
        )


def test_numbers_reproducible_from_written_csvs(full_report):
    _, _, _, out = full_report
    fits = pd.read_csv(out / "fits.csv").set_index("fit")
    cf = pd.read_csv(out / "count_fit.csv")
    assert fits.loc["count_3d_vs_gt", "r2"] == pytest.approx(
        linear_fit(cf["count_3d"], cf["gt_seed_count"]).r2, rel=1e-9
    )
    assert fits.loc["count_3d_total_vs_gt", "r2"] == pytest.approx(
        linear_fit(cf["count_3d_total"], cf["gt_seed_count"]).r2, rel=1e-9
    )
    assert fits.loc["count_3d_vs_weight", "split_rmse"] == pytest.approx(
        split_rmse(cf["count_3d_total"], cf["gt_seed_weight_g"]), rel=1e-9
    )
    vw = pd.read_csv(out / "count2d_views.csv")
    assert fits.loc["count_2d_all_views_vs_gt", "r2"] == pytest.approx(
        linear_fit(vw["count_2d"], vw["gt_seed_count"]).r2, rel=1e-9
    )
    abl = pd.read_csv(out / "ablation_per_panicle.csv")
    ci = pd.read_csv(out / "ablation_ci.csv")
    got = ci[(ci["variant"] == "full-cloud-icp") & (ci["metric"] == "ab_mse")].iloc[0]
    assert got["ci_low"] == pytest.approx(
        mean_ci(abl.loc[abl["variant"] == "full-cloud-icp", "ab_mse"]).low, rel=1e-9
    )
    npp = pd.read_csv(out / "noise_per_panicle.csv")
    nci = pd.read_csv(out / "noise_ci.csv")
    got = nci[(nci["scale"] == 8.0) & (nci["metric"] == "ab_mse")].iloc[0]
    assert got["mean"] == pytest.approx(npp.loc[npp["scale"] == 8.0, "ab_mse"].mean(), rel=1e-9)
    shown = pd.read_csv(out / "seed_patches.csv")
    assert list(shown["which"]) == ["best"] * 3 + ["worst"] * 3
    assert shown["ssim"].iloc[0] >= shown["ssim"].iloc[3]


def test_partial_run_renders_with_notes(partial_run, tmp_path):
    """Reconstruct only (ours, unscored; no noise, validation, count2d, dataset): notes, no broken image."""
    out = tmp_path / "out"
    assert main(["report", str(partial_run), "--out", str(out)]) == 0
    text = (out / "index.html").read_text()
    for msg in (
        "No <code>noise.csv</code>",
        "No <code>validation.csv</code>",
        "No <code>&lt;panicle&gt;/count2d.json</code>",
        "No ground-truth count",
        "not found here",
        "nothing to compare",
    ):
        assert msg in text, msg
    page = read_page(out / "index.html")
    assert page.srcs == ["cloud.png"]
    assert all((out / s).is_file() for s in page.srcs)
    if CHROMIUM.is_file():
        assert all(w > 0 for _, w in check_images_in_chromium(out, tmp_path))


def test_missing_pose_leaves_out_the_rendered_patches_with_a_note(missing_pose_run, tmp_path):
    """A shown seed's frame without a pose: photo patches only, and the page names the InputError.

    Six of the median panicle's eight seeds are shown, so at least three of its four frames, of
    which at least two lack a pose; the note names the first of them (sorted ids).
    """
    out = tmp_path / "out"
    assert main(["report", str(missing_pose_run), "--out", str(out)]) == 0
    shown = pd.read_csv(out / "seed_patches.csv", dtype={"frame_id": str})
    frame = min(f for f in shown["frame_id"] if f != "000")
    assert (
        f'<p class="note">Rendered patches not shown (InputError: no pose for frame {frame}); '
        "the scores are those of score_seeds.csv.</p>"
    ) in (out / "index.html").read_text()
    assert "seed_patches.png" in read_page(out / "index.html").srcs


def test_bad_run_folder_exits_2(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "no results" in capsys.readouterr().err


@pytest.mark.skipif(
    not CHROMIUM.is_file(),
    reason="headless check needs Debian's chromium at /usr/bin/chromium (apt-get install chromium)",
)
def test_page_works_offline_in_headless_chromium(full_report):
    """Every image loads, nothing is fetched from outside the report folder, every link resolves, no
    script fails, and the 3D viewer draws the cloud and, when its box is clicked, the seed sites."""
    tmp, _, _, out = full_report
    seen = browser_probe(out, tmp)
    assert seen["errors"] == []
    assert len(seen["images"]) == 10
    bad = [s for s, w in seen["images"] if not w]
    assert not bad, f"images that did not load: {bad}"
    outside = [u for u in seen["resources"] if not u.startswith(("file:", "data:"))]
    assert not outside, f"requests that left the page: {outside}"
    for href in seen["links"]:
        if href.startswith("#"):
            assert href[1:] in seen["ids"], href
        else:
            assert "://" not in href and (out / href).is_file(), href
    c = seen["canvas"]
    assert c is not None, "no viewer canvas"
    assert c["nonblank"] >= 400, c  # the 400 points of the cloud (2 x 2 px each) cover at least 400 px
    assert c["red_before"] == 0 < c["red_after"], c  # seed sites drawn only once switched on


@pytest.mark.skipif(not CHROMIUM.is_file(), reason="needs Debian's chromium at /usr/bin/chromium")
def test_the_browser_probe_sees_a_request_that_leaves_the_page(tmp_path):
    """The offline check can fail: a page that asks the network for an image has that request listed."""
    out = tmp_path / "page"
    out.mkdir()
    (out / "index.html").write_text(
        '<!DOCTYPE html><html><head></head><body><img src="http://example.invalid/x.png"></body></html>'
    )
    seen = browser_probe(out, tmp_path)
    assert seen["resources"] == ["http://example.invalid/x.png"]
    assert seen["images"] == [["http://example.invalid/x.png", 0]] and seen["canvas"] is None
