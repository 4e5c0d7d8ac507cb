"""A campaign's summary from its stored rows (never by re-reading traces): summary.md and three figures.

- kpi_distributions.png: histograms of the shift KPIs over all cases;
- pass_fail.png: the fraction of passing cases per variant (rows) and fault (columns);
- sensitivity.png: each KPI against each parameter the variants vary (grid, Latin hypercube), with the
  rank correlation (Spearman) in each panel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

KPIS = ("max_shift_s", "max_prefill_s", "min_torque_ratio", "max_jerk_mps3", "max_plate_degc")


def _params(rows: list[dict]) -> dict[str, np.ndarray]:
    """Numeric --set values that differ between cases (sensors.seed aside), the nominal value where a case does
    not set one: the campaign's inputs."""
    vals: dict[str, list[float]] = {}
    for i, r in enumerate(rows):
        for item in (r.get("sets") or "").split():
            key, _, v = item.partition("=")
            try:
                x = float(v)
            except ValueError:
                continue
            vals.setdefault(key, [np.nan] * len(rows))[i] = x
    from plant.params import load_params

    nominal = load_params("detailed")
    out: dict[str, np.ndarray] = {}
    for k, v in vals.items():
        section, _, name = k.partition(".")
        base = nominal.get(section, {}).get(name)
        arr = np.array(v)
        if isinstance(base, (int, float)):  # a case that does not set it runs at the nominal value
            arr[np.isnan(arr)] = float(base)
        if k != "sensors.seed" and len(set(np.round(arr[np.isfinite(arr)], 12).tolist())) > 1:
            out[k] = arr
    return out


def _kpi(rows: list[dict], name: str) -> np.ndarray:
    return np.array([np.nan if r.get(name) is None else float(r[name]) for r in rows])


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return float("nan")
    rx, ry = np.argsort(np.argsort(x[ok])), np.argsort(np.argsort(y[ok]))
    return float(np.corrcoef(rx, ry)[0, 1])


def _rho(r: float) -> str:
    return "n/a" if not np.isfinite(r) else f"{r:+.2f}"


def summarise(spec: dict, rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kpis = [k for k in KPIS if np.isfinite(_kpi(rows, k)).any()]
    fig, axes = plt.subplots(1, max(len(kpis), 1), figsize=(3.2 * max(len(kpis), 1), 2.8))
    for ax, k in zip(np.atleast_1d(axes), kpis):
        v = _kpi(rows, k)
        ax.hist(v[np.isfinite(v)], bins=20, color="#4a7ab5")
        ax.set_title(k, fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "kpi_distributions.png", dpi=100)
    plt.close(fig)

    variants = list(dict.fromkeys(r["variant"] for r in rows))
    faults = list(dict.fromkeys(r["fault"] for r in rows))
    grid = np.full((len(variants), len(faults)), np.nan)
    for i, v in enumerate(variants):
        for j, f in enumerate(faults):
            sel = [r["passed"] for r in rows if r["variant"] == v and r["fault"] == f]
            if sel:
                grid[i, j] = np.mean(sel)
    fig, ax = plt.subplots(figsize=(1.2 * len(faults) + 3, 0.3 * len(variants) + 1.6))
    ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(len(faults)), faults, rotation=30, ha="right", fontsize=7)
    ax.set_yticks(range(len(variants)), variants, fontsize=7)
    ax.set_title("fraction of cases passing: variant x fault", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "pass_fail.png", dpi=100)
    plt.close(fig)

    params = _params(rows)
    corr: dict[tuple[str, str], float] = {}
    if params and kpis:
        fig, axes = plt.subplots(len(kpis), len(params), figsize=(3 * len(params), 2.4 * len(kpis)), squeeze=False)
        for i, k in enumerate(kpis):
            y = _kpi(rows, k)
            for j, (p, x) in enumerate(params.items()):
                ax = axes[i][j]
                ax.scatter(x, y, s=8, c=["#2e7d32" if r["passed"] else "#c62828" for r in rows])
                corr[(k, p)] = _spearman(x, y)
                ax.set_title(f"rho {_rho(corr[(k, p)])}", fontsize=8)
                if i == len(kpis) - 1:
                    ax.set_xlabel(p, fontsize=7)
                if j == 0:
                    ax.set_ylabel(k, fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "sensitivity.png", dpi=90)
        plt.close(fig)

    passed = sum(r["passed"] for r in rows)
    errors = [r for r in rows if r.get("error")]
    lines = [
        f"# Campaign {spec['name']}",
        "",
        f"{len(rows)} cases ({len(variants)} variants x {len(faults)} faults x scenarios {', '.join(spec['scenarios'])}"
        f" x {len(spec.get('seeds', [0]))} seeds): **{passed} passed**, {len(rows) - passed} failed, "
        f"{len(errors)} with an error. Wall time of the cases: {sum(r.get('wall_s', 0.0) for r in rows):.0f} s.",
        "",
        "| KPI | min | median | max |",
        "|---|---|---|---|",
    ]
    for k in kpis:
        v = _kpi(rows, k)
        v = v[np.isfinite(v)]
        lines.append(f"| {k} | {v.min():.4g} | {np.median(v):.4g} | {v.max():.4g} |")
    lines += ["", "![KPI distributions](kpi_distributions.png)", "", "![pass/fail](pass_fail.png)", ""]
    if corr:
        lines += ["Sensitivity (Spearman's rank correlation of each KPI with each parameter):", ""]
        lines += ["| KPI | " + " | ".join(params) + " |", "|---|" + "---|" * len(params)]
        for k in kpis:
            lines.append(f"| {k} | " + " | ".join(_rho(corr[(k, p)]) for p in params) + " |")
        lines += ["", "![sensitivity](sensitivity.png)", ""]
    failing = [r for r in rows if not r["passed"]]
    if failing:
        lines += ["Failed cases:", ""]
        for r in failing[:50]:
            lines.append(f"- {r['scenario']} / {r['variant']} / {r['fault']}: {r.get('error') or r.get('failures')}")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
