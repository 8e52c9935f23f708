"""Every figure, regenerated from result files alone (PNG and PDF; matplotlib Agg).

    python -m studies.figures [--results results] [--logs RUN_DIR ...]

Reads what exists under ``--results`` and writes into each study's ``figures/`` folder;
a figure whose inputs are missing is skipped with a message saying which file it needs.

==========================  ================================================================
``compare/``                ``trajectories_<env>`` (every method on the same scenes),
                            ``dual_model_<env>`` (safety-only against goal-only, the report's
                            Fig. 6 view), ``latency`` (per-step compute time), and training
                            curves from the ``log.csv`` beside each learned checkpoint:
                            ``training_stage1_<env>`` (Fig. 2), ``training_goal_only_<env>``
                            (Fig. 3), ``training_cac_vs_unrestricted_<env>``
``calibration/``            ``calibration_<env>_<method>`` (scatter and reliability) and
                            ``heatmap_<env>_<method>`` (``V1`` over the workspace)
``robustness/``             ``robustness_<env>`` (success and collision against each axis)
``ablations/``              ``ablations_<env>``
``cartpole/``               ``cartpole`` (Stage-1 and final policy trajectories, bounds)
==========================  ================================================================

``--logs`` adds training run directories (each with ``log.csv`` and ``config.json``) to
the ones found through ``compare/resolved.json``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from studies.store import atomic_write

__all__ = [
    "calibration_figures",
    "compare_figures",
    "latency_figure",
    "main",
    "robustness_figures",
    "save",
    "training_figures",
    "trajectory_figures",
]

METHOD_COLORS = {
    "nominal": "#7f7f7f", "cbf_qp": "#1f77b4", "mpc_cbf": "#17becf", "cac": "#d62728",
    "cac+shield": "#9467bd", "safety_only": "#2ca02c", "goal_only": "#ff7f0e",
    "balanced": "#8c564b", "unrestricted": "#e377c2", "cac+cert": "#bcbd22",
}


def color(method: str) -> str:
    return METHOD_COLORS.get(method, "#000000")


def save(fig, path: Path) -> list[Path]:
    """Write ``path`` as .png and .pdf (atomically) and close the figure."""
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for ext in ("png", "pdf"):
        p = path.with_suffix(f".{ext}")
        with atomic_write(p, "wb") as f:
            fig.savefig(f, format=ext, dpi=150, bbox_inches="tight")
        written.append(p)
    plt.close(fig)
    return written


def _skip(what: str, need: str) -> None:
    print(f"figures: skipped {what}: needs {need}")


def _short(env_id: str) -> str:
    return env_id.split("/")[-1]


# -- trajectories -------------------------------------------------------------------------------
def load_trajectories(results: Path) -> list[dict]:
    """Every recorded episode under ``results/trajectories`` as a dict (meta + arrays)."""
    current = None
    resolved = results / "resolved.json"
    if resolved.exists():  # leave out trajectories of runs the study no longer has
        current = {r["run_hash"] for r in json.loads(resolved.read_text())["study"]["runs"]}
    out = []
    for p in sorted((results / "trajectories").glob("*.npz")):
        with np.load(p, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if current is not None and meta["run_hash"] not in current:
                continue
            d = {k: z[k] for k in z.files if k != "meta"}
            d.update(meta)
        out.append(d)
    return out


def draw_scene(ax, t: dict) -> None:
    xmin, xmax, ymin, ymax = t["bounds"]
    ax.add_patch(plt.Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, lw=1.5))
    infl = float(t["robot_radius"] + t["safety_margin"])
    for cx, cy, r in t["obstacles"]:
        ax.add_patch(plt.Circle((cx, cy), r, color="0.45", zorder=1))
        ax.add_patch(plt.Circle((cx, cy), r + infl, fill=False, ls=":", color="0.45", lw=0.8))
    ax.plot(*t["start"][:2], "k^", ms=7, zorder=5)
    ax.add_patch(plt.Circle(tuple(t["goal"]), float(t["goal_tolerance"]), color="gold",
                            zorder=4, alpha=0.9))
    ax.set_xlim(xmin - 0.2, xmax + 0.2)
    ax.set_ylim(ymin - 0.2, ymax + 0.2)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_path(ax, t: dict, label: str | None = None, **kw) -> None:
    xy = t["states"][:, :2]
    c = kw.pop("color", color(t["method"]))
    ax.plot(xy[:, 0], xy[:, 1], color=c, lw=1.4, label=label, zorder=3, **kw)
    end = {"collision": "x", "success": "o", "timeout": "s"}.get(t["outcome"], ".")
    ax.plot(xy[-1, 0], xy[-1, 1], end, color=c, ms=6, mew=2, zorder=6)


def trajectory_figures(results: Path, methods: Iterable[str] | None = None,
                       name: str = "trajectories", max_scenes: int = 4,
                       titles: dict[str, str] | None = None) -> list[Path]:
    """Per environment: the recorded scenes, every method's path on each."""
    trajs = [t for t in load_trajectories(results) if "obstacles" in t and t["variant"]
             == "default"]
    if methods is not None:
        methods = list(methods)
        trajs = [t for t in trajs if t["method"] in methods]
    if not trajs:
        _skip(f"{name} in {results}", "recorded trajectories (study.record > 0)")
        return []
    written = []
    for env in dict.fromkeys(t["env"] for t in trajs):
        et = [t for t in trajs if t["env"] == env]
        seeds = sorted({t["seed"] for t in et})[:max_scenes]
        rank = {m: i for i, m in enumerate(METHOD_COLORS)}
        order = methods or sorted({t["method"] for t in et}, key=lambda m: rank.get(m, 99))
        fig, axes = plt.subplots(1, len(seeds), figsize=(3.6 * len(seeds), 3.9), squeeze=False)
        for ax, s in zip(axes[0], seeds, strict=True):
            scene = [t for t in et if t["seed"] == s]
            draw_scene(ax, scene[0])
            for m in order:
                for t in scene:
                    if t["method"] == m:
                        draw_path(ax, t, label=m)
            ax.set_title(f"scene {s}", fontsize=9)
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize=8,
                   frameon=False, bbox_to_anchor=(0.5, -0.08))
        fig.suptitle((titles or {}).get(env) or f"{_short(env)}: every method on the same "
                     f"scenes (x collision, o success, square timeout)", fontsize=10)
        written += save(fig, results / "figures" / f"{name}_{_short(env)}")
    return written


def dual_model_figure(results: Path) -> list[Path]:
    """Safety-only against goal-only on the same scenes, with their rates (Fig. 6)."""
    pair = ["safety_only", "goal_only"]
    trajs = load_trajectories(results)
    if not all(any(t["method"] == m for t in trajs) for m in pair):
        _skip("dual-model view", "recorded safety_only and goal_only trajectories")
        return []
    rows = pd.read_csv(results / "episodes.csv")
    titles = {}
    for env in dict.fromkeys(rows.env):
        r = rows[(rows.env == env) & rows.method.isin(pair)]
        text = []
        for m in pair:
            g = r[r.method == m]
            if len(g):
                text.append(f"{m}: success {100 * (g.outcome == 'success').mean():.0f}%, "
                            f"collision {100 * (g.outcome == 'collision').mean():.0f}%, "
                            f"clearance {g.mean_clearance.mean():.2f} m (n={len(g)})")
        titles[env] = f"{_short(env)} dual-model view\n" + "; ".join(text)
    return trajectory_figures(results, pair, name="dual_model", titles=titles)


def latency_figure(results: Path) -> list[Path]:
    """Per-step compute time per method: episode medians (box) and p90 (dots), log scale."""
    path = results / "episodes.csv"
    if not path.exists():
        _skip("latency", str(path))
        return []
    rows = pd.read_csv(path)
    envs = list(dict.fromkeys(rows.env))
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 3.6), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        r = rows[rows.env == env]
        ms = list(dict.fromkeys(r.method))
        data = [r[r.method == m].median_step_ms.clip(lower=1e-4).to_numpy() for m in ms]
        bp = ax.boxplot(data, showfliers=False, patch_artist=True)
        for patch, m in zip(bp["boxes"], ms, strict=True):
            patch.set_facecolor(color(m))
            patch.set_alpha(0.6)
        for i, m in enumerate(ms):
            p90 = r[r.method == m].p90_step_ms.median()
            ax.plot(i + 1, p90, "k_", ms=14, mew=2)
        ax.set_xticks(range(1, len(ms) + 1), ms, rotation=35, ha="right", fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel("compute per step, ms")
        ax.set_title(f"{_short(env)} (box: episode medians; bar: median p90)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return save(fig, results / "figures" / "latency")


# -- training curves ------------------------------------------------------------------------------
def find_training_logs(results: Path, extra: Iterable[Path] = ()) -> dict[tuple[str, str], Path]:
    """(env id, method) -> a training run directory holding ``log.csv``."""
    dirs: list[Path] = [Path(p) for p in extra]
    resolved = results / "resolved.json"
    if resolved.exists():
        for run in json.loads(resolved.read_text())["study"]["runs"]:
            if run.get("checkpoint"):
                p = Path(run["checkpoint"])
                dirs.append(p if p.is_dir() else p.parent)
    found = {}
    for d in dirs:
        cfg = d / "config.json"
        if (d / "log.csv").exists() and cfg.exists():
            c = json.loads(cfg.read_text())
            found.setdefault((c["env_id"], c["method"]), d)
    return found


def _smooth(y: pd.Series, n: int = 50) -> pd.Series:
    return y.rolling(n, min_periods=1).mean()


def _training_panels(log, panels, shape, size, colour, title, path) -> list[Path]:
    """One figure of training curves, a panel per ``(column, title)``; success panels also
    show the collision rate."""
    fig, axes = plt.subplots(*shape, figsize=size)
    for ax, (col, name) in zip(np.ravel(axes), panels, strict=True):
        _curves(ax, log, col, col, colour, smooth=20)
        if col == "success_rate":
            _curves(ax, log, "collision_rate", "collision_rate", "#d62728")
            ax.legend(fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("env steps", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save(fig, path)


def _curves(ax, log: pd.DataFrame, col: str, label: str, c: str, smooth: int = 1) -> None:
    if col not in log or log[col].isna().all():
        return
    d = log[["env_step", col]].dropna()
    ax.plot(d.env_step, _smooth(d[col], smooth), color=c, lw=1.2, label=label)


def training_figures(results: Path, logs: dict[tuple[str, str], Path]) -> list[Path]:
    """Fig. 2 (Stage 1), Fig. 3 (goal-only) and CAC against unrestricted, per environment."""
    from learners.reproduce import read_log  # (torch: only for the training curves)

    written = []
    out = results / "figures"
    envs = sorted({e for e, _ in logs})
    if not logs:
        _skip("training curves", "log.csv beside the learned checkpoints (or --logs DIR)")
    for env in envs:
        read = {m: read_log(d / "log.csv") for (e, m), d in logs.items() if e == env}
        stage1 = read.get("safety_only")
        if stage1 is None and "cac" in read:
            stage1 = read["cac"][read["cac"].stage == "stage1"]
        if stage1 is not None and len(stage1):
            written += _training_panels(
                stage1, [("ep_return_r1", "episode return r1"), ("ep_length", "episode length"),
                         ("success_rate", "success / collision rate"), ("q1_loss", "Q1 loss"),
                         ("actor_loss", "actor loss"),
                         ("certificate_mean", "mean certificate c")],
                (2, 3), (11, 5.5), "#2ca02c", f"{_short(env)}: Stage 1 (safety-only) training",
                out / f"training_stage1_{_short(env)}")
        else:
            _skip(f"Stage-1 training curves ({env})", "a safety_only or cac log.csv")
        goal = read.get("goal_only")
        if goal is not None:
            written += _training_panels(
                goal, [("ep_return_r2", "episode return r2"), ("ep_length", "episode length"),
                       ("success_rate", "success / collision rate"), ("q2_loss", "Q2 loss")],
                (1, 4), (14, 3.2), "#ff7f0e", f"{_short(env)}: goal-only baseline training",
                out / f"training_goal_only_{_short(env)}")
        else:
            _skip(f"goal-only training curves ({env})", "a goal_only log.csv")
        two = {m: read[m] for m in ("cac", "unrestricted") if m in read}
        if two:
            fig, axes = plt.subplots(1, 4, figsize=(14, 3.2))
            for m, log in two.items():
                s2 = log[log.stage == "stage2"]
                for ax, col in zip(axes, ("success_rate", "collision_rate", "ep_return_r1",
                                          "cos_step_g1"), strict=True):
                    _curves(ax, s2, col, m, color(m), smooth=20 if col == "cos_step_g1" else 1)
                    ax.set_title(f"Stage 2: {col}", fontsize=9)
                    ax.set_xlabel("env steps", fontsize=8)
            axes[3].axhline(0.0, color="k", lw=0.8, ls=":")
            axes[0].legend(fontsize=8)
            fig.suptitle(f"{_short(env)}: CAC (restricted, Eq. 3) against unrestricted Stage 2",
                         fontsize=10)
            fig.tight_layout()
            written += save(fig, out / f"training_cac_vs_unrestricted_{_short(env)}")
        else:
            _skip(f"CAC vs unrestricted curves ({env})", "a cac or unrestricted log.csv")
    return written


def compare_figures(results: Path, logs: Iterable[Path] = ()) -> list[Path]:
    results = Path(results)
    written = trajectory_figures(results)
    written += dual_model_figure(results)
    written += latency_figure(results)
    written += training_figures(results, find_training_logs(results, logs))
    return written


# -- calibration ----------------------------------------------------------------------------------
def calibration_figures(results: Path) -> list[Path]:
    """Certificate against empirical safe rate (scatter + reliability) and V1 heatmaps."""
    path = results / "calibration.csv"
    if not path.exists():
        _skip("calibration", str(path))
        return []
    from studies.calibration import result_key
    from studies.stats import reliability_bins

    df = pd.read_csv(path)
    stats = json.loads((results / "stats.json").read_text()) if \
        (results / "stats.json").exists() else {}
    written = []
    if "variant" not in df:  # files written before variants were recorded
        df["variant"] = "default"
    for (env, method, variant), g in df.groupby(["env", "method", "variant"], sort=False):
        default = variant == "default"
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 4))
        a1.scatter(g.certificate, g.safe_rate, s=12, alpha=0.6, color=color(method))
        a1.plot([0, 1], [0, 1], "k:", lw=0.8)
        s = stats.get(result_key(env, method, variant), {})
        if s:
            a1.set_title(f"Spearman {s['spearman']:.2f} [{s['spearman_lo']:.2f}, "
                         f"{s['spearman_hi']:.2f}], AUROC {s['auroc']:.2f}", fontsize=9)
        a1.set_xlabel("certificate c(s0) = (1 - gamma) V1(s0)")
        a1.set_ylabel("empirical safe-episode rate")
        b = reliability_bins(g.certificate.to_numpy(), g.safe_rate.to_numpy(), n_bins=10)
        a2.bar(b["centre"], b["rate"], width=b["width"], alpha=0.6, color=color(method),
               edgecolor="k")
        a2.plot([0, 1], [0, 1], "k:", lw=0.8)
        a2.set_xlabel("certificate bin")
        a2.set_ylabel("mean safe rate in bin")
        a2.set_title("reliability", fontsize=9)
        label = method if default else f"{method} [{variant}]"
        fig.suptitle(f"{_short(env)} {label}: safety-critic calibration "
                     f"({len(g)} start states)", fontsize=10)
        fig.tight_layout()
        name = f"calibration_{_short(env)}_{method}" + ("" if default else f"_{variant}")
        written += save(fig, results / "figures" / name)
    for p in sorted(results.glob("heatmap_*.npz")):
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        meta = json.loads(str(d.pop("meta")))
        fig, ax = plt.subplots(figsize=(5, 4.4))
        xs, ys, c = d["xs"], d["ys"], d["certificate"]
        im = ax.pcolormesh(xs, ys, c, shading="auto", cmap="viridis", vmin=0, vmax=1)
        fig.colorbar(im, ax=ax, label="c(s) = (1 - gamma) V1(s)")
        t = {"bounds": d["bounds"], "obstacles": d["obstacles"],
             "start": d.get("start", d["goal"]), "goal": d["goal"],
             "robot_radius": d["robot_radius"], "safety_margin": d["safety_margin"],
             "goal_tolerance": d["goal_tolerance"]}
        draw_scene(ax, t)
        v = meta.get("variant", "default")
        label = meta["method"] + ("" if v == "default" else f" [{v}]")
        ax.set_title(f"{_short(meta['env'])} {label}, scene {meta['seed']}\n"
                     f"c(s) at rest, heading toward the goal", fontsize=9)
        written += save(fig, results / "figures" / p.stem)
    return written


# -- robustness, ablations, cartpole ---------------------------------------------------------
def robustness_figures(results: Path) -> list[Path]:
    """Success and collision (95% Wilson bands) against each perturbation axis."""
    path = results / "table.csv"
    if not path.exists():
        _skip("robustness", str(path))
        return []
    t = pd.read_csv(path)
    t = t[t.variant.str.contains("=")].copy()
    t["axis"] = t.variant.str.split("=").str[0]
    t["value"] = t.variant.str.split("=").str[1].astype(float)
    written = []
    for env, te in t.groupby("env", sort=False):
        axes_names = list(dict.fromkeys(te.axis))
        fig, axes = plt.subplots(2, len(axes_names), figsize=(3.8 * len(axes_names), 6),
                                 squeeze=False)
        for j, axis in enumerate(axes_names):
            ta = te[te.axis == axis]
            for method, g in ta.groupby("method", sort=False):
                g = g.sort_values("value")
                for i, rate in enumerate(("success", "collision")):
                    ax = axes[i, j]
                    ax.plot(g.value, 100 * g[rate], "o-", color=color(method), label=method,
                            ms=3)
                    ax.fill_between(g.value, 100 * g[f"{rate}_lo"], 100 * g[f"{rate}_hi"],
                                    color=color(method), alpha=0.12)
                    ax.set_ylabel(f"{rate} %")
                    ax.set_xlabel(axis)
                    ax.set_ylim(-2, 102)
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"{_short(env)}: robustness", fontsize=10)
        fig.tight_layout()
        written += save(fig, results / "figures" / f"robustness_{_short(env)}")
    return written


def ablation_figures(results: Path) -> list[Path]:
    path = results / "table.csv"
    if not path.exists():
        _skip("ablations", str(path))
        return []
    t = pd.read_csv(path)
    written = []
    for env, te in t.groupby("env", sort=False):
        labels = [f"{m}\n{v}" if v != "default" else m for m, v in zip(te.method, te.variant,
                                                                       strict=True)]
        x = np.arange(len(te))
        fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(te)), 3.8))
        for off, rate, c in ((-0.2, "success", "#2ca02c"), (0.2, "collision", "#d62728")):
            err = np.vstack([te[rate] - te[f"{rate}_lo"], te[f"{rate}_hi"] - te[rate]]) * 100
            ax.bar(x + off, 100 * te[rate], 0.4, yerr=err, color=c, alpha=0.7, label=rate,
                   capsize=2)
        ax.set_xticks(x, labels, fontsize=7, rotation=30, ha="right")
        ax.set_ylabel("%")
        ax.legend(fontsize=8)
        ax.set_title(f"{_short(env)}: ablations (95% Wilson intervals)", fontsize=10)
        written += save(fig, results / "figures" / f"ablations_{_short(env)}")
    return written


def cartpole_figure(results: Path) -> list[Path]:
    trajs = [t for t in load_trajectories(results) if "cartpole" in t["env"].lower()]
    if not trajs:
        _skip("cartpole", f"recorded trajectories in {results / 'trajectories'}")
        return []
    meta = json.loads((results / "bounds.json").read_text()) if \
        (results / "bounds.json").exists() else {"x_max": 2.4, "theta_max": 0.21, "target": 1.0}
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    seen = set()
    for t in trajs:
        m = t["method"]
        dt = 0.02
        ts = dt * np.arange(len(t["states"]))
        lab = m if m not in seen else None
        seen.add(m)
        ax1.plot(ts, t["states"][:, 0], color=color(m), lw=1, label=lab)
        ax2.plot(ts, t["states"][:, 2], color=color(m), lw=1, label=lab)
    for ax, b, name in ((ax1, meta["x_max"], "cart position x, m"),
                        (ax2, meta["theta_max"], "pole angle, rad")):
        ax.axhline(b, color="k", ls="--", lw=0.8)
        ax.axhline(-b, color="k", ls="--", lw=0.8)
        ax.set_xlabel("time, s")
        ax.set_ylabel(name)
    ax1.axhline(meta["target"], color="gold", lw=1.5, label="target")
    ax1.legend(fontsize=8)
    fig.suptitle("CartPole: intermediate (Stage-1) and final policies inside the safe box",
                 fontsize=10)
    fig.tight_layout()
    return save(fig, results / "figures" / "cartpole")


def main(argv: list[str] | None = None) -> list[Path]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--logs", type=Path, nargs="*", default=[],
                    help="extra training run directories (log.csv + config.json)")
    args = ap.parse_args(argv)
    r = args.results
    written: list[Path] = []
    makers = [("compare", lambda d: compare_figures(d, args.logs)),
              ("calibration", calibration_figures), ("robustness", robustness_figures),
              ("ablations", ablation_figures), ("cartpole", cartpole_figure)]
    for name, make in makers:
        if (r / name).is_dir():
            written += make(r / name)
        else:
            _skip(f"{name} figures", f"{r / name}/ (python -m studies.{name})")
    for p in written:
        print(f"wrote {p}")
    return written


if __name__ == "__main__":
    main()
