"""The sweep's comparisons: the paper's two are the score's own per-seed values, the others match naive
references, and the harness writes one row per panicle x scale x trial x measure."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from metrics.patches import centre_pixel, circle_mask, half_size, luma
from metrics.render import Render
from metrics.sampler import SeedSample
from metrics.seed_scores import photo_crops, score_seeds
from metrics.similarity import ssim_map
from metrics.sweep import COMBINATIONS, PAPER, combination_values
from tests.metrics.seed_reference import score_seed


def _pair(seed: int, radius: float = 6.0):
    """A textured photo with a seed-sized patch, and a render window of the same square (blurred, shifted)."""
    rng = np.random.default_rng(seed)
    photo = (rng.random((60, 60, 3)) * 255).astype(np.uint8)
    photo = np.clip(photo.astype(float) + 60 * np.sin(np.arange(60) / 3.0)[:, None, None], 0, 255).astype(
        np.uint8
    )
    s = SeedSample(1, 30.3, 29.6, radius, 100, 1.0)
    x, y = centre_pixel((s.u, s.v))
    h = half_size(radius)
    alpha = photo[y - h : y + h + 1, x - h : x + h + 1]
    beta = np.roll(alpha, 1, axis=1).copy()
    beta[:2] = 0  # an empty render strip
    depth = np.where(beta.max(axis=2) > 0, 0.3, 0.0).astype(np.float32)
    return photo, s, alpha, Render(beta, depth), circle_mask(radius)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("smooth", [0.0, 1.0])
def test_the_paper_pair_is_the_score_itself(seed, smooth):
    photo, s, alpha, window, circle = _pair(seed)
    v = combination_values(alpha, window.rgb, circle, smooth)
    (score,) = score_seeds(photo_crops(photo, [s]), [s.radius_px], [[window]], smooth)  # the score's batch
    assert v[COMBINATIONS.index(PAPER[0])] == score.mse[0]
    assert v[COMBINATIONS.index(PAPER[1])] == score.ssim[0]
    assert v[COMBINATIONS.index("grey/minmax/intensity/psnr")] == score.psnr[0]
    ref = score_seed(photo, window, s, smooth)  # the per-patch functions, seed by seed
    assert v[COMBINATIONS.index(PAPER[0])] == pytest.approx(ref.mse, rel=1e-12)
    assert v[COMBINATIONS.index(PAPER[1])] == pytest.approx(ref.ssim, rel=1e-12)
    assert v[COMBINATIONS.index("grey/minmax/intensity/psnr")] == pytest.approx(ref.psnr, rel=1e-12)


def _reference_values(alpha_crop, beta_crop, circle, smooth):
    """The sweep's values plane by plane and comparison by comparison with metrics.similarity's own
    per-patch functions (the implementation before the planes were stacked; SSIMs one map at a time)."""
    from scipy.ndimage import gaussian_filter

    from metrics.patches import normalise
    from metrics.seed_scores import SMOOTH_TRUNCATE
    from metrics.similarity import gradient, gradient_mse, laplacian, psnr

    def channels(crop, colour):
        return (
            [luma(crop)] if colour == "grey" else [crop[..., k].astype(np.float64) / 255.0 for k in range(3)]
        )

    def sm(x):
        return gaussian_filter(x, smooth, mode="nearest", truncate=SMOOTH_TRUNCATE) if smooth > 0 else x

    out = {}
    for colour in ("grey", "rgb"):
        for norm in ("minmax", "none"):
            acc: dict[str, list[float]] = {}
            for a, b in zip(channels(alpha_crop, colour), channels(beta_crop, colour)):
                if norm == "minmax":
                    a, b = normalise(a, circle), normalise(b, circle)
                sa, sb = sm(a), sm(b)
                (ay, ax), (by, bx) = gradient(sa), gradient(sb)
                la, lb = laplacian(sa), laplacian(sb)
                for key, v in (
                    ("intensity/mse", float(((a - b) ** 2)[circle].mean())),
                    ("intensity/psnr", psnr(a, b, circle)),
                    ("gradient/mse", gradient_mse(sa, sb, circle)),
                    ("laplacian/mse", float(((la - lb) ** 2)[circle].mean())),
                    ("intensity/ssim", ssim_map(a, b)[circle].mean() if np.ptp([a, b]) else 1.0),
                    (
                        "gradient/ssim",
                        0.5 * ssim_map(ay, by)[circle].mean() + 0.5 * ssim_map(ax, bx)[circle].mean(),
                    ),
                    ("laplacian/ssim", ssim_map(la, lb)[circle].mean() if np.ptp([la, lb]) else 1.0),
                ):
                    acc.setdefault(key, []).append(float(v))
            out.update({f"{colour}/{norm}/{k}": float(np.mean(v)) for k, v in acc.items()})
    return np.array([out[c] for c in COMBINATIONS])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("smooth", [0.0, 1.0, 2.0])
def test_the_stacked_planes_give_the_per_plane_values(seed, smooth):
    """All 8 planes of a seed are filtered as one stack; every combination is the per-plane value."""
    _, _, alpha, window, circle = _pair(seed, radius=4.0 + seed)
    got = combination_values(alpha, window.rgb, circle, smooth)
    want = _reference_values(alpha, window.rgb, circle, smooth)
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12), [
        (c, g, w) for c, g, w in zip(COMBINATIONS, got, want) if not np.isclose(g, w, rtol=1e-12, atol=1e-12)
    ]


def test_other_combinations_match_naive_references():
    _, _, alpha, window, circle = _pair(3)
    v = dict(zip(COMBINATIONS, combination_values(alpha, window.rgb, circle, 0.0)))
    a, b = luma(alpha), luma(window.rgb)
    assert v["grey/none/intensity/mse"] == pytest.approx(float(((a - b) ** 2)[circle].mean()), rel=1e-12)
    per = []
    for k in range(3):
        ca, cb = alpha[..., k].astype(float), window.rgb[..., k].astype(float)
        lo, hi = ca[circle].min(), ca[circle].max()
        lo2, hi2 = cb[circle].min(), cb[circle].max()
        na, nb = (ca - lo) / (hi - lo), (cb - lo2) / (hi2 - lo2)
        per.append(ssim_map(na, nb)[circle].mean())
    assert v["rgb/minmax/intensity/ssim"] == pytest.approx(float(np.mean(per)), rel=1e-12)
    # a pure brightness change: invisible to minmax normalisation, visible without it
    dim = (alpha.astype(float) * 0.5).astype(np.uint8)
    w = dict(zip(COMBINATIONS, combination_values(alpha, dim, circle, 0.0)))
    assert w["grey/none/intensity/mse"] > 0.01 and w["grey/minmax/intensity/mse"] < 1e-3


def test_identical_patches_are_perfect_in_every_comparison():
    _, _, alpha, _, circle = _pair(4)
    v = dict(zip(COMBINATIONS, combination_values(alpha, alpha.copy(), circle, 1.0)))
    for name, x in v.items():
        if name.endswith("/mse"):
            assert x == 0, name
        elif name.endswith("/ssim"):
            assert x == pytest.approx(1.0), name
        else:
            assert x >= 100.0, name  # PSNR of identical patches: metrics.similarity.psnr's cap


def test_a_sweep_run_writes_every_measure_and_the_paper_pair_responds(tiny_dataset, tmp_path):
    from bench import experiments
    from bench.experiments.sweep import sweep_run
    from metrics.panicle_score import ScoreConfig
    from metrics.sampler import SamplerConfig
    from reconstruct.config import PipelineConfig

    run = tmp_path / "run"
    experiments.prepare_frames(str(tiny_dataset), str(run), "p000", PipelineConfig())
    cfg = ScoreConfig(sampler=SamplerConfig(k=4), leave_one_view_out=True)  # 64 seeds: a quick run
    table, summary = sweep_run(tiny_dataset, run, ["p000"], [0.0, 8.0], 2, 0, PipelineConfig(), cfg,
                               smooths=(0.0, 1.0))  # fmt: skip
    rows = list(csv.DictReader(table.read_text().splitlines()))
    assert len(rows) == 2 * 2 * 2 * 2 * len(COMBINATIONS)
    summ = {r["measure"]: r for r in csv.DictReader(summary.read_text().splitlines())}
    assert len(summ) == 2 * 2 * len(COMBINATIONS)
    for c in PAPER:  # scale 8 is far worse than 0: both of the paper's choices see it
        assert float(summ[f"lovo/s1/{c}"]["spearman_scale"]) > 0.5 and summ[f"lovo/s1/{c}"]["paper"] == "1"
    # resumable: a second call recomputes nothing and writes the same bytes
    before = table.read_bytes()
    sweep_run(tiny_dataset, run, ["p000"], [0.0, 8.0], 2, 0, PipelineConfig(), cfg, smooths=(0.0, 1.0))
    assert table.read_bytes() == before


@pytest.mark.parametrize("bad", ["-1", "nan", "x", ""])
def test_bad_smoothing_lists_are_one_line(tiny_dataset, tmp_path, capsys, bad):
    from bench.cli import main

    assert main(["sweep", str(tiny_dataset), "--out", str(tmp_path / "run"), "--smooths", bad]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--smooths" in err[0]
    assert not (tmp_path / "run").exists()


def test_a_sweep_without_ground_truth_runs_and_says_the_true_error_is_absent(tiny_dataset, tmp_path, capsys):
    """gt/ removed: the noise response is measured, the true-error columns are empty, and a note says so."""
    import shutil

    from bench.cli import main

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    shutil.rmtree(data / "p000" / "gt")
    run = tmp_path / "run"
    args = ["sweep", str(data), "--out", str(run), "--panicle", "p000", "--scales", "0,8", "--trials", "2"]
    assert main([*args, "--smooths", "1", "--k", "4", "--no-lovo"]) == 0
    err = capsys.readouterr().err
    assert "1 of 1 panicles have no ground truth" in err and "true-error columns" in err
    rows = list(csv.DictReader((run / "sweep.csv").read_text().splitlines()))
    assert rows and all(r["trans_mm_median"] == "" for r in rows)
    summ = {r["measure"]: r for r in csv.DictReader((run / "sweep_summary.csv").read_text().splitlines())}
    assert all(r["spearman_error"] in ("", "nan") for r in summ.values())
    assert float(summ[f"s1/{PAPER[0]}"]["spearman_scale"]) > 0.5  # the noise response: gradient MSE sees it


def test_a_table_of_many_seeds_is_each_seed_s_values():
    """combination_table stacks seeds by patch size; each row equals that seed's combination_values."""
    from metrics.sweep import combination_table

    rng = np.random.default_rng(9)
    alphas, betas, radii = [], [], []
    for j in range(12):
        r = float(rng.choice([3.0, 4.5, 6.0]))
        _, _, a, w, _ = _pair(20 + j, radius=r)
        alphas.append(a)
        betas.append(w.rgb)
        radii.append(r)
    for smooth in (0.0, 1.0):
        table = combination_table(alphas, betas, radii, smooth)
        assert table.shape == (12, len(COMBINATIONS))
        for j in range(12):
            one = combination_values(alphas[j], betas[j], circle_mask(radii[j]), smooth)
            np.testing.assert_allclose(table[j], one, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="one render crop and one radius per photo crop"):
        combination_table(alphas, betas[:3], radii)
