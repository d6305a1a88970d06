"""TODO: module docstring."""

from __future__ import annotations

import numpy as np

# ------------------------------------------------------------------ metric validation


VALIDATION_METRICS = (
    "ab_mse",
    "ab_ssim",
    "lovo_ab_mse",
    "lovo_ab_ssim",
    "psnr",
    "rel_ab_mse",
    "lovo_rel_ab_mse",
)
TRUE_ERRORS = ("trans_mm_median", "rot_deg_median", "chamfer_mm")


def validation(noise_rows: list[dict] | None, ablation_rows: list[dict] | None) -> list[dict]:
    """Spearman correlations between each αβ metric and the true errors.

    Over all panicles x scales (noise, per-trial means) and over all
    panicles x variants (ablation); for noise also between the scale and each
    metric's per-panicle means (the paper's "response to introduced noise").
    A good metric has positive correlation for MSE and negative for SSIM/PSNR.
    Sources ``noise`` / ``ablation`` pool all panicles; ``noise-within`` /
    ``ablation-within`` are the mean over panicles of each panicle's own
    correlation (n = panicles with at least three rows), which leaves out the
    differences between panicles' baseline scores.  ``ablation-ceiling`` is the
    pooled correlation a metric would reach if it ranked every panicle's rows
    perfectly while keeping each panicle's own set of scores (its values
    re-assigned in the order of the true error, increasing for MSE, decreasing
    for SSIM and PSNR): what the panicles' differing baselines leave attainable.
    """
    from reports.stats import spearman

    out = []

    def rho(rows: list[dict], m: str, against: str) -> float | None:
        x = [r.get(against) for r in rows]
        y = [r.get(m) for r in rows]
        if any(v is None for v in x + y):
            return None
        return spearman(np.array(x, float), np.array(y, float))  # nan with fewer than 3 pairs

    def add(source: str, rows: list[dict], against: str) -> None:
        for m in VALIDATION_METRICS:
            pooled = rho(rows, m, against)
            if pooled is not None:
                out.append(
                    {"source": source, "metric": m, "against": against, "n": len(rows), "spearman": pooled}
                )
        # Within panicle: each panicle's own correlation, averaged over the panicles that have one.
        by: dict[str, list[dict]] = {}
        for r in rows:
            by.setdefault(str(r["panicle"]), []).append(r)
        for m in VALIDATION_METRICS:
            rhos = [v for rs in by.values() if (v := rho(rs, m, against)) is not None and np.isfinite(v)]
            if rhos:
                out.append(
                    {
                        "source": f"{source}-within",
                        "metric": m,
                        "against": against,
                        "n": len(rhos),
                        "spearman": float(np.mean(rhos)),
                    }
                )
        if source != "ablation":
            return
        for m in VALIDATION_METRICS:
            ideal: list[dict] = []
            for rs in by.values():
                if any(r.get(m) is None or r.get(against) is None for r in rs):
                    break
                vals = sorted(float(r[m]) for r in rs)
                if "mse" not in m:
                    vals = vals[::-1]
                order = sorted(range(len(rs)), key=lambda i: float(rs[i][against]))
                ideal += [{against: rs[i][against], m: v} for i, v in zip(order, vals)]
            else:
                if ideal:
                    out.append(
                        {
                            "source": "ablation-ceiling",
                            "metric": m,
                            "against": against,
                            "n": len(ideal),
                            "spearman": rho(ideal, m, against),
                        }
                    )

    if noise_rows:
        groups: dict[tuple, list[dict]] = {}
        for r in noise_rows:
            groups.setdefault((r["panicle"], float(r["scale"])), []).append(r)
        means = []
        for (pid, scale), rs in sorted(groups.items()):
            row = {"panicle": pid, "scale": scale}
            for k in VALIDATION_METRICS + TRUE_ERRORS:
                vals = [r.get(k) for r in rs if r.get(k) not in (None, "")]
                row[k] = float(np.mean(np.array(vals, float))) if vals else None
            means.append(row)
        add("noise", means, "scale")
        for e in TRUE_ERRORS:
            add("noise", means, e)
    if ablation_rows:
        for e in TRUE_ERRORS:
            add("ablation", ablation_rows, e)
    return out
