"""`panicle report`: page, figures and tables from a hand-made run folder (no pipeline).

The run folder is written here with the harness's own table writers
(``bench.harness.ablation_tables``, ``table_csv``, ``validation``) from
synthetic numbers, so the test checks the report against
``reports.stats`` on exactly the inputs it reads. Every number on the page
carries ``data-key`` / ``data-value``; the test reads them back.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench import experiments as harness
from bench.cli import main
from reports.stats import linear_fit, mean_ci, split_rmse

VARIANTS = ("ours", "no-shift", "no-final-opt", "full-cloud-icp", "arm-kinematics")
N_PANICLES = 6
W, H = 64, 48
K = [[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]]
CHROMIUM = Path("/usr/bin/chromium")


# ------------------------------------------------------------------ a fake but consistent run


def _ring_poses(n: int = 4, radius: float = 0.2) -> list[np.ndarray]:
    """Cameras on a horizontal ring looking at the origin (world z up, OpenCV camera axes)."""
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n
        c = radius * np.array([np.cos(a), np.sin(a), 0.0])
        z = -c / np.linalg.norm(c)
        y = np.array([0.0, 0.0, -1.0])
        x = np.cross(y, z)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], axis=1)
        T[:3, 3] = c
        out.append(T)
    return out


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def make_dataset(root: Path, rng) -> pd.DataFrame:
    from PIL import Image

    ids = [f"q{i:02d}" for i in range(N_PANICLES)]
    gt = 1000 + 300 * np.arange(N_PANICLES) + rng.integers(-40, 40, N_PANICLES)
    table = pd.DataFrame(
        {
            "panicle_id": ids,
            "variety": ["a", "b"] * (N_PANICLES // 2),
            "gt_seed_count": gt,
            "gt_seed_weight_g": np.round(gt * 0.025 + rng.normal(0, 1.0, N_PANICLES), 3),
        }
    )
    root.mkdir(parents=True)
    table.to_csv(root / "panicles.csv", index=False)
    _write_json(
        root / "synth.json",
        {
            "format_version": 1,
            "config": {
                "tier": {"name": "tiny", "n_views": 4, "width": W, "height": H},
                "n_panicles": N_PANICLES,
                "seed": 7,
            },
        },
    )
    poses = _ring_poses()
    for pid in ids:
        _write_json(
            root / pid / "calib.json",
            {"width": W, "height": H, "K_left": K, "K_right": K, "T_left_right": np.eye(4).tolist()},
        )
        _write_json(
            root / pid / "poses.json",
            {"frames": [{"id": f"{k:03d}", "T_world_cam": T.tolist()} for k, T in enumerate(poses)]},
        )
        (root / pid / "left").mkdir()
        for k in range(4):
            img = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
            Image.fromarray(img).save(root / pid / "left" / f"{k:03d}.png")
    return table


def make_run(
    run: Path, ds: Path, table: pd.DataFrame, rng, *, variants=VARIANTS, noise=True, count2d=True, scores=True
) -> dict:
    """Write RUN/<pid>/<variant>/ files, count2d.json, and (optionally) ablation, noise and validation tables."""
    from reconstruct.io import write_ply, write_seed_sites_ply

    poses = _ring_poses()
    rows, c2d = [], {}
    for i, pid in enumerate(table["panicle_id"]):
        gt = int(table.loc[i, "gt_seed_count"])
        for j, v in enumerate(variants):
            f = run / pid / v
            f.mkdir(parents=True)
            pts = rng.normal(0, 0.01, (400, 3)) * [1, 1, 2.5]
            write_ply(
                f / "cloud.ply",
                pts,
                rng.integers(60, 255, (400, 3), dtype=np.uint8),
                np.repeat(np.arange(4), 100),
            )
            write_seed_sites_ply(f / "seed_sites.ply", pts[:25])
            _write_json(
                f / "poses.json",
                {"frames": [{"id": f"{k:03d}", "T_world_cam": T.tolist()} for k, T in enumerate(poses)]},
            )
            count = int(round(0.8 * gt + rng.normal(0, 30) - 40 * j))
            total = round(float(gt + rng.normal(0, 20) - 30 * j), 1)
            _write_json(f / "count.json", {"count": count, "clusters": count - 3, "total_estimate": total})
            row = {"panicle": pid, "variant": v, "count": count, "clusters": count - 3, "count_total": total}
            if scores:
                s = {
                    "ab_mse": float(0.03 + 0.004 * j + rng.normal(0, 0.002)),
                    "ab_ssim": float(0.3 - 0.03 * j + rng.normal(0, 0.01)),
                    "psnr": float(14 - j + rng.normal(0, 0.3)),
                    "n_seeds": 8,
                    "n_images": 4,
                    "renderer": "numpy",
                    "point_size": 2,
                    "lovo_ab_mse": None,
                    "lovo_ab_ssim": None,
                    "seed": 0,
                    "config": {"sampler": {"k": 2, "seed": 0}},
                }
                s["lovo_rel_ab_mse"] = (
                    1.0 + 0.05 * j + 10 * (s["ab_mse"] - 0.03)
                )  # no extra draw: the stream stays as it was
                _write_json(f / "score.json", s)
                seeds = pd.DataFrame(
                    {
                        "image": np.repeat(np.arange(4), 2),
                        "frame_id": [f"{k:03d}" for k in np.repeat(np.arange(4), 2)],
                        "seed": np.arange(1, 9),
                        "u": rng.uniform(26, 38, 8),
                        "v": rng.uniform(20, 28, 8),
                        "radius": 3.5,
                        "coverage": 0.9,
                        "mse": rng.uniform(0.01, 0.1, 8),
                        "ssim": rng.uniform(-0.2, 0.6, 8),
                        "psnr": 12.0,
                        "lovo_mse": np.nan,
                        "lovo_ssim": np.nan,
                        "lovo_psnr": np.nan,
                    }
                )
                seeds.to_csv(f / "score_seeds.csv", index=False)
                row.update({k: s[k] for k in ("ab_mse", "ab_ssim", "psnr", "n_seeds", "lovo_rel_ab_mse")})
                e = {
                    "trans_mm_median": float(0.5 + j + rng.uniform(0, 0.3)),
                    "trans_mm_p90": 2.0,
                    "rot_deg_median": 0.1 * (j + 1),
                    "rot_deg_p90": 0.5,
                    "chamfer_mm": float(0.2 + 0.1 * j),
                }
                _write_json(f / "pose_error.json", e)
                row.update(e)
            _write_json(f / "timing.json", {"register": 1.5 + j, "fuse": 0.2, "count": 0.3})
            _write_json(
                f / "run.json",
                {
                    "panicle": pid,
                    "dataset": str(ds),
                    "variant": v,
                    "version": "0.1.0",
                    "git_commit": "abc123",
                    "date": "2026-01-01T00:00:00+00:00",
                    "seed": None,
                    "config": {"variant": v, "register": {"use_shift_search": v != "no-shift"}},
                    "versions": {"python": "3.11", "numpy": np.__version__},
                },
            )
            rows.append(row)
        if count2d:
            counts = [int(round(0.5 * gt + rng.normal(0, 60))) for _ in range(4)]
            c2d[pid] = {
                "views_90": ["000", "001", "002", "003"],
                "azimuth_deg": [0.0, 90.0, 180.0, -90.0],
                "counts_90": counts,
                "fully_visible_90": [True, True, True, i != 2],
                "all_fully_visible": i != 2,
                "per_image": {f"{k:03d}": c for k, c in enumerate(counts)},
            }
            _write_json(run / pid / "count2d.json", c2d[pid])
    out = {"rows": rows, "count2d": c2d}
    if scores:
        gt_counts = dict(zip(table["panicle_id"], table["gt_seed_count"].astype(int)))
        abl, summary = harness.ablation_tables([dict(r) for r in rows], list(variants), gt_counts)
        (run / "ablation.csv").write_text(abl)
        (run / "ablation_summary.csv").write_text(summary)
    if noise:
        nrows = []
        for i, pid in enumerate(table["panicle_id"]):
            for s in (0.0, 2.0, 8.0):
                for t in range(2):
                    nrows.append(
                        {
                            "panicle": pid,
                            "scale": s,
                            "trial": t,
                            "ab_mse": 0.03 + 0.002 * s + rng.normal(0, 0.002),
                            "ab_ssim": 0.3 - 0.01 * s + rng.normal(0, 0.01),
                            "psnr": 14 - 0.2 * s,
                            "n_seeds": 8,
                            "trans_mm_median": 0.4 * s * (1 + rng.uniform(0, 0.1)),
                            "rot_deg_median": 0.03 * s,
                            "chamfer_mm": 0.1 + 0.05 * s,
                        }
                    )
                    nrows[-1]["lovo_rel_ab_mse"] = 1.0 + 0.02 * s + 10 * (nrows[-1]["ab_mse"] - 0.03)
        (run / "noise.csv").write_text(harness.table_csv(nrows, harness.NOISE_COLUMNS))
        out["noise"] = nrows
        abl_rows = harness.read_csv_rows(run / "ablation.csv") if scores else None
        val = harness.validation(harness.read_csv_rows(run / "noise.csv"), abl_rows)
        (run / "validation.csv").write_text(
            harness.table_csv(val, ("source", "metric", "against", "n", "spearman"))
        )
    return out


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
        if tag in ("script", "link"):
            self.scripts += 1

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


def check_images_in_chromium(out: Path, tmp: Path) -> list:
    """[(src, naturalWidth)] of every <img>, from headless Chromium (a copy of the page with a tiny load script)."""
    probe = out / "_probe.html"
    text = (out / "index.html").read_text(encoding="utf-8")
    script = (
        "<script>window.addEventListener('load',function(){var r=[];for(const i of document.images)"
        "r.push([i.getAttribute('src'),i.naturalWidth]);var p=document.createElement('pre');p.id='imgcheck';"
        "p.textContent=JSON.stringify(r);document.body.appendChild(p);});</script>"
    )
    probe.write_text(text.replace("</body>", script + "</body>"), encoding="utf-8")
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
                f"--user-data-dir={tmp / 'chromium-profile'}",
                "--virtual-time-budget=10000",
                "--allow-file-access-from-files",
                "--dump-dom",
                probe.as_uri(),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        probe.unlink()
    m = re.search(r'<pre id="imgcheck">(.*?)</pre>', res.stdout, re.S)
    assert m, f"chromium did not run the probe (rc {res.returncode}): {res.stderr[-500:]}"
    import html as _html

    return json.loads(_html.unescape(m.group(1)))


# ------------------------------------------------------------------ tests


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    rng = np.random.default_rng(5)
    table = make_dataset(tmp / "ds", rng)
    made = make_run(tmp / "run", tmp / "ds", table, rng)
    out = tmp / "out"
    assert main(["report", str(tmp / "run"), "--out", str(out)]) == 0
    return tmp, table, made, out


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


def test_numbers_match_reports_stats(full_report):
    tmp, table, made, out = full_report
    page = read_page(out / "index.html")
    gt = dict(zip(table["panicle_id"], table["gt_seed_count"].astype(float)))
    wt = dict(zip(table["panicle_id"], table["gt_seed_weight_g"]))
    ours = {r["panicle"]: float(r["count"]) for r in made["rows"] if r["variant"] == "ours"}
    tot = {r["panicle"]: float(r["count_total"]) for r in made["rows"] if r["variant"] == "ours"}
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

    # 2D vs 3D: the fully visible panicles (all but q02), one view each drawn with default_rng(0) in id order
    elig = [p for p in sorted(made["count2d"]) if made["count2d"][p]["all_fully_visible"]]
    assert "q02" not in elig and len(elig) == N_PANICLES - 1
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

    # ablation means and CIs, over the six panicles
    for v in VARIANTS:
        for m in ("ab_mse", "ab_ssim", "lovo_rel_ab_mse", "trans_mm_median"):
            ci = mean_ci([r[m] for r in made["rows"] if r["variant"] == v])
            assert value(page, f"variant.{v}.{m}.mean") == pytest.approx(ci.mean, rel=1e-12)
            assert value(page, f"variant.{v}.{m}.ci_low") == pytest.approx(ci.low, rel=1e-12)
            assert value(page, f"variant.{v}.{m}.ci_high") == pytest.approx(ci.high, rel=1e-12)

    # noise: trial means per panicle, then mean and CI over panicles
    nz = pd.DataFrame(made["noise"])
    for s in (0.0, 2.0, 8.0):
        for m in ("ab_ssim", "lovo_rel_ab_mse"):
            per = nz[nz["scale"] == s].groupby("panicle")[m].mean().to_numpy()
            ci = mean_ci(per)
            assert value(page, f"scale.{s:g}.{m}.mean") == pytest.approx(ci.mean, rel=1e-12)
            assert value(page, f"scale.{s:g}.{m}.ci_high") == pytest.approx(ci.high, rel=1e-12)

    # validation: the run's Spearman values, unchanged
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


def test_partial_run_renders_with_notes(tmp_path):
    """Only reconstruct (ours, no scores), no noise / validation / count2d, dataset gone: notes, no broken images."""
    rng = np.random.default_rng(1)
    table = make_dataset(tmp_path / "ds", rng)
    make_run(
        tmp_path / "run",
        tmp_path / "ds",
        table.iloc[:3].reset_index(drop=True),
        rng,
        variants=("ours",),
        noise=False,
        count2d=False,
        scores=False,
    )
    shutil.rmtree(tmp_path / "ds")
    out = tmp_path / "out"
    assert main(["report", str(tmp_path / "run"), "--out", str(out)]) == 0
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
def test_every_image_loads_in_headless_chromium(full_report):
    tmp, _, _, out = full_report
    imgs = check_images_in_chromium(out, tmp)
    assert len(imgs) == 7
    bad = [s for s, w in imgs if not w]
    assert not bad, f"images that did not load: {bad}"
