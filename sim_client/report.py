"""The prediction benchmark's report: ``report.json``, ``report.md``, ``rollout.png``,
``constant_command.png`` (paper Table I, Fig. 4, Fig. 5).

Rendered only from the report dict that :func:`sim_client.bench.run_bench` builds (also saved as
``report.json``), so a report can be re-rendered without the server: :func:`write_report`.
matplotlib is imported here only, lazily, with the Agg backend (no display on the runners).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

# Paper Table I (next-step error on the validation set), columns as COLUMNS below.
# Row names as our leaderboard spells them: the paper's "Linear" / "MLP" are the NP variants.
PAPER_TABLE_I: dict[str, tuple[float | None, ...]] = {
    "Koopman-PA (Poly3+Cross+Trig)":
        (0.1616, 0.59, 72, 0.0950, 0.0871, 0.0928, 0.0971, 0.1348, 0.0714, 0.1003, 0.3246),
    "Koopman-PA (Poly2+Cross+Trig)":
        (0.1621, 0.55, 64, 0.0950, 0.0869, 0.0928, 0.0972, 0.1380, 0.0715, 0.1000, 0.3247),
    "Koopman-PA (Poly3+Cross)":
        (0.1622, 0.43, 56, 0.0949, 0.0871, 0.0927, 0.0972, 0.1386, 0.0716, 0.1001, 0.3247),
    "Koopman-NP (Poly3+Cross+Trig)":
        (0.1697, 0.34, 49, 0.0978, 0.1123, 0.0942, 0.1012, 0.1378, 0.0729, 0.1410, 0.3309),
    "Koopman-NP (Poly2+Cross+Trig)":
        (0.1702, 0.28, 43, 0.0978, 0.1122, 0.0942, 0.1013, 0.1409, 0.0729, 0.1409, 0.3311),
    "Koopman-NP (Poly3+Cross)":
        (0.1702, 0.24, 37, 0.0978, 0.1122, 0.0941, 0.1013, 0.1414, 0.0731, 0.1408, 0.3308),
    "Linear-PA":
        (0.1762, 0.016, None, 0.1439, 0.0894, 0.1404, 0.1473, 0.1429, 0.0739, 0.1026, 0.3294),
    "Linear-NP":
        (0.1821, 0.007, None, 0.1449, 0.1135, 0.1404, 0.1493, 0.1436, 0.0740, 0.1424, 0.3326),
    "Component-Wise Linear":
        (0.1831, 0.016, None, 0.1450, 0.1136, 0.1404, 0.1493, 0.1440, 0.0743, 0.1425, 0.3354),
    "MLP-PA":
        (0.1974, 296.4, None, 0.1888, 0.1207, 0.2024, 0.1741, 0.1503, 0.1075, 0.1326, 0.3329),
    "MLP-NP":
        (0.1987, 298.2, None, 0.1852, 0.1310, 0.2059, 0.1619, 0.1408, 0.0986, 0.1568, 0.3378),
    "Integrator":
        (0.2888, None, None, 0.1753, 0.1725, 0.1775, 0.1731, 0.2355, 0.1537, 0.1894, 0.5693),
}
# Section VI-B, after 12 steps (6 s): RMSE_pos and RMSE_phys of the paper's models.
PAPER_12STEP_POS = {"Koopman-PA (Poly3+Cross+Trig)": 0.188, "Linear-PA": 0.374, "MLP-PA": 0.668}
PAPER_12STEP_PHYS = {"Koopman-PA (Poly3+Cross+Trig)": 0.123, "Linear-PA": 0.197, "MLP-PA": 0.370}
PAPER_KOOPMAN = "Koopman-PA (Poly3+Cross+Trig)"
STRUCTURED = "SE2-Koopman-PA (Poly3+Cross+Trig)"

COLUMNS: tuple[tuple[str, str], ...] = (
    ("rmse_phys", "RMSE phys"),
    ("train_time_s", "Train time (s)"),
    ("lift_dim", "Lift dim"),
    ("rmse_pos", "RMSE pos (m)"),
    ("rmse_vel", "RMSE vel (m/s)"),
    ("rmse_px", "X (m)"),
    ("rmse_py", "Y (m)"),
    ("rmse_yaw", "Yaw (rad)"),
    ("rmse_vx", "Vx (m/s)"),
    ("rmse_vy", "Vy (m/s)"),
    ("rmse_wz", "Yaw rate (rad/s)"),
)
BASELINE_KINDS = ("linear", "component_linear", "mlp", "integrator")


def _fmt(v: Any, key: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if key == "lift_dim":
        return str(int(v))
    if key == "train_time_s":
        return f"{v:.3f}" if v < 10 else f"{v:.1f}"
    return f"{v:.4f}"


def table_groups(board: list[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    """Table I's groups from the leaderboard (already sorted by RMSE_phys).

    Koopman PA top 3, Koopman NP top 3 (plus the paper's chosen model when it is not among
    them, so its row is always there), SE(2) models top 3, and every baseline.
    """
    rows = sorted(board, key=lambda r: r["rmse_phys"])
    pa = [r for r in rows if r["kind"] == "koopman" and r["phase"]]
    np_ = [r for r in rows if r["kind"] == "koopman" and not r["phase"]]
    top_pa = pa[:3]
    chosen = [r for r in pa[3:] if r["model"] == PAPER_KOOPMAN]
    for r in chosen:
        rank = pa.index(r) + 1
        top_pa = [*top_pa, {**r, "model": f"{r['model']} (paper's choice; rank {rank})"}]
    groups = [
        ("Koopman, phase augmented (top 3 by RMSE phys)", top_pa),
        ("Koopman, no phase (top 3)", np_[:3]),
        ("SE(2)-structured Koopman (top 3)", [r for r in rows if r["kind"] == "se2_koopman"][:3]),
        ("Baselines", [r for r in rows if r["kind"] in BASELINE_KINDS]),
    ]
    return [(g, rs) for g, rs in groups if rs]


def one_step_table(board: list[dict[str, Any]]) -> str:
    """Markdown of the one-step table; a *paper* row under each row Table I has."""
    head = ["Model", *[c[1] for c in COLUMNS], "12-step RMSE pos (m)"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for group, rows in table_groups(board):
        out.append(f"| **{group}** |" + " |" * (len(head) - 1))
        for r in rows:
            cells = [_fmt(r.get(k), k) for k, _ in COLUMNS]
            out.append(f"| {r['model']} | " + " | ".join(cells)
                       + f" | {_fmt(r.get('rollout_rmse_pos_final'))} |")
            base = r["model"].split(" (paper's choice")[0]
            if base in PAPER_TABLE_I:
                p = PAPER_TABLE_I[base]
                cells = [_fmt(v, k) for v, (k, _) in zip(p, COLUMNS, strict=True)]
                out.append("| &nbsp;&nbsp;*paper* | " + " | ".join(f"*{c}*" for c in cells)
                           + f" | *{_fmt(PAPER_12STEP_POS.get(base))}* |")
    return "\n".join(out)


def _final(curves: dict[str, Any], label: str, key: str = "rollout_rmse_pos") -> float | None:
    c = curves.get(label) or {}
    v = c.get(key)
    return float(v[-1]) if v else None


def check_bar(report: dict[str, Any]) -> dict[str, Any]:
    """Issue 3's bar for the structured model on the held-out windows, at the last step:
    RMSE_pos <= 0.188 m (the paper's Koopman figure), <= half of Linear-PA's, < Integrator's."""
    curves = report["curves"]
    s = report.get("structured")
    se2, lin = _final(curves, s) if s else None, _final(curves, "Linear-PA")
    integ = _final(curves, "Integrator")
    checks = []
    if se2 is not None:
        checks.append({"check": "<= 0.188 m (paper's Koopman-PA)", "value": se2,
                       "limit": 0.188, "pass": se2 <= 0.188})
        if lin is not None:
            checks.append({"check": "<= 0.5 x Linear-PA", "value": se2, "limit": 0.5 * lin,
                           "pass": se2 <= 0.5 * lin})
        if integ is not None:
            checks.append({"check": "< Integrator", "value": se2, "limit": integ,
                           "pass": se2 < integ})
    return {"model": s, "checks": checks,
            "pass": bool(checks) and all(c["pass"] for c in checks)}


def _short(label: str) -> str:
    return label.replace(" (Poly3+Cross+Trig)", "")


def plot_rollout(report: dict[str, Any], path: Path) -> None:
    """Fig. 4: 12-step RMSE_phys and RMSE_pos, mean and +-1 std band, log y axis (the
    paper's dictionary drifts an order of magnitude past the others)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.8), dpi=90)
    for ax, key, title in ((axes[0], "rollout_rmse_phys", "RMSE$_{phys}$"),
                           (axes[1], "rollout_rmse_pos", "RMSE$_{pos}$ (m)")):
        for label in report["plotted"]:
            c = report["curves"].get(label) or {}
            mean, std = c.get(key), c.get(key + "_std")
            if not mean:
                continue
            k = list(range(1, len(mean) + 1))
            (line,) = ax.plot(k, mean, marker="o", ms=3, label=_short(label))
            if std:
                lo = [max(m - s, m * 0.05) for m, s in zip(mean, std, strict=True)]
                hi = [m + s for m, s in zip(mean, std, strict=True)]
                ax.fill_between(k, lo, hi, color=line.get_color(), alpha=0.15)
        ax.set_yscale("log")
        ax.set_xlabel(f"rollout step (dt = {report['sweep']['request'].get('dt', 0.5)} s)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[1].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_constant(report: dict[str, Any], path: Path) -> None:
    """Fig. 5: the held-out constant-command trajectory and every model's rollout, x-y plane.
    Axes are fitted to the truth (with margin) so a diverging model leaves the frame instead
    of shrinking the truth to a dot; its error is in the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cc = report["constant_command"]
    tr = cc["truth"]
    fig, ax = plt.subplots(figsize=(6.0, 5.2), dpi=90)
    s = cc["stride"]
    n = cc["steps"] * s + 1  # the truth over the rollout's horizon only
    ax.plot(tr["px"][:n], tr["py"][:n], color="k", lw=2, label="ground truth (MuJoCo)")
    ax.plot(tr["px"][: cc["steps"] * s + 1 : s], tr["py"][: cc["steps"] * s + 1 : s], "ko", ms=3)
    for label, m in cc["models"].items():
        ax.plot(m["px"], m["py"], marker="o", ms=3, lw=1.2,
                label=f"{_short(label)} (end err {m['pos_error'][-1]:.2f} m)")
    xs, ys = tr["px"][:n], tr["py"][:n]
    span = max(max(xs) - min(xs), max(ys) - min(ys), 0.5)
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
    ax.set_xlim(cx - 0.8 * span, cx + 0.8 * span)
    ax.set_ylim(cy - 0.8 * span, cy + 0.8 * span)
    ax.set_aspect("equal")
    c = cc["command"]
    ax.set_title(f"constant command vx={c['vx']}, vy={c['vy']}, wz={c['wz']}; "
                 f"{cc['steps']} steps", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _shared(report: dict[str, Any]) -> str:
    """The shared accumulation seconds per family, e.g. ``koopman 111.7 s, se2_koopman 20.4 s``."""
    seen: dict[str, float] = {}
    kinds = {r["model"]: r["kind"] for r in report["leaderboard"]}
    for label, c in report["curves"].items():
        sec = (c.get("dataset") or {}).get("shared_accumulation_seconds")
        if sec:
            fam = "se2_koopman" if kinds.get(label) == "se2_koopman" else "koopman/linear"
            seen.setdefault(fam, float(sec))
    return ", ".join(f"{k} {v:.1f} s" for k, v in seen.items()) or "none"


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if a is None or b in (None, 0) else f"{a / b:.2f}x"


def _clip_note(curves: dict[str, Any], label: str, other: str) -> str:
    """Why a clipped Koopman model can lose one step ahead: how much clipping moved its A."""
    c, o = (curves.get(label) or {}).get("clipping"), (curves.get(other) or {}).get("clipping")
    if not c or not c.get("clipped"):
        return ""
    txt = (f" Spectral clipping (which the paper applies) moved {c['clipped']} eigenvalues of its"
           f" A (spectral radius {c['spectral_radius_before']:.3f} before) and changed A by "
           f"{c['frobenius_change']:.2f} in Frobenius norm")
    if o and o.get("frobenius_change") is not None:
        txt += (f", against {o.get('clipped')} eigenvalues and {o['frobenius_change']:.2f} for "
                f"{other}")
    return txt + "; the clipped A no longer is the least-squares fit."


def findings(report: dict[str, Any]) -> list[str]:
    """Each difference from the paper, with our numbers and the reason as far as we know it.

    Every sentence that compares is computed from the numbers, so a run that turns out the
    other way says so instead of repeating the paper.
    """
    board = {r["model"]: r for r in report["leaderboard"]}
    curves = report["curves"]
    out: list[str] = []
    best = min(report["leaderboard"], key=lambda r: r["rmse_phys"])
    kp, lin = board.get(PAPER_KOOPMAN), board.get("Linear-PA")
    integ, mlp = board.get("Integrator"), board.get("MLP-PA")
    paper_best = [r for r in report["leaderboard"] if r["kind"] != "se2_koopman"]
    pb = min(paper_best, key=lambda r: r["rmse_phys"]) if paper_best else None
    out.append(
        f"**Best one-step model.** Paper: {PAPER_KOOPMAN} (RMSE phys 0.1616). Here: "
        f"{best['model']} ({best['rmse_phys']:.4f}); among the paper's models "
        + (f"{pb['model']} ({pb['rmse_phys']:.4f})" if pb else "-")
        + (f", and {PAPER_KOOPMAN} has {kp['rmse_phys']:.4f} (rank "
           f"{[r['model'] for r in paper_best].index(PAPER_KOOPMAN) + 1} of {len(paper_best)})"
           if kp else "") + "."
    )
    if kp and lin:
        red = 1 - kp["rmse_pos"] / lin["rmse_pos"]
        phys_better = kp["rmse_phys"] < lin["rmse_phys"]
        out.append(
            f"**One-step Koopman-PA vs Linear-PA.** Paper: RMSE phys 0.1616 vs 0.1762 and a "
            f"34 % lower position error. Here: {kp['rmse_phys']:.4f} vs {lin['rmse_phys']:.4f}"
            f" ({'Koopman better' if phys_better else 'Linear better'}), position error "
            f"{abs(100 * red):.0f} % {'lower' if red >= 0 else 'higher'} for Koopman-PA."
            + ("" if phys_better else _clip_note(curves, PAPER_KOOPMAN, "Linear-PA"))
        )
    kp12, lin12 = _final(curves, PAPER_KOOPMAN), _final(curves, "Linear-PA")
    int12, mlp12 = _final(curves, "Integrator"), _final(curves, "MLP-PA")
    if kp12 is not None and lin12 is not None:
        beats = [lbl for lbl in ("Integrator",) if int12 is not None and kp12 > int12]
        out.append(
            f"**12-step Koopman-PA vs Linear-PA (the main difference).** Paper: 0.188 vs 0.374 m "
            f"(0.50x). Here: {kp12:.3f} vs {lin12:.3f} m ({_ratio(kp12, lin12)})"
            + (f"; the Integrator, which needs no data, reaches {int12:.3f} m"
               if int12 is not None else "")
            + (" and beats both" if beats and lin12 > (int12 or 0) else "") + ". "
            "The paper's dictionary (powers, pairwise products, sin/cos of single entries) has "
            "no cos(yaw)·v or sin(yaw)·v observables, so no linear map of its lifted state can "
            "rotate the body-frame velocity by the heading into the window frame "
            "(docs/models.md). Position predictions are right while the heading is still near "
            "the window's 0 and drift as the robot turns; 6 s of our command schedules (|wz| up "
            "to 0.8 rad/s, redrawn every 0.5 s) turn it a lot. Linear-PA has the same "
            "limitation. Why the paper saw 0.188 m we cannot check from its text (how much its "
            "validation rollouts turn, or how it expresses the pose, is not stated)."
        )
    if integ:
        worse = [lbl for lbl, c in curves.items()
                 if lbl.startswith(("Koopman", "Linear", "Component")) and c.get("rollout_rmse_pos")
                 and int12 is not None and c["rollout_rmse_pos"][-1] < int12]
        out.append(
            f"**Integrator.** Paper: worst one-step model (RMSE phys 0.2888). Here: "
            f"{integ['rmse_phys']:.4f} one-step and {int12:.3f} m at 12 steps; "
            + (f"{len(worse)} paper-dictionary/linear models beat it at 12 steps"
               if worse else "no paper-dictionary or linear model beats it at 12 steps")
            + ". The pretrained unitree_rl_gym policy tracks its command closely in MuJoCo "
            "(heading-frame velocities, docs/sim_client.md), so v' = u is a good guess, and the "
            "integrator composes the pose with the heading, which the paper's dictionary cannot."
        )
    if mlp and mlp12 is not None:
        cfg = report["config"]
        out.append(
            f"**MLP.** Paper: MLP-PA 12-step RMSE pos 0.668 m, 296 s to train. Here: "
            f"{mlp12:.3f} m, {mlp['train_time_s']:.0f} s, trained on at most "
            f"{cfg.get('mlp_samples')} transitions (the sweep's `max_train_samples`) for "
            f"{cfg.get('mlp_epochs') or 400} epochs, so it is not the paper's full-data MLP. "
            + ("It beats Linear-PA at 12 steps: unlike the linear dictionaries it can represent "
               "the rotation by the heading." if lin12 is not None and mlp12 < lin12 else
               "It does not beat Linear-PA at 12 steps, as in the paper.")
            + (f" The structured model reaches {se12:.3f} m."
               if (se12 := _final(curves, STRUCTURED)) is not None else "")
        )
    mags = [(k, board[k]["rmse_phys"] / PAPER_TABLE_I[k][0]) for k in PAPER_TABLE_I if k in board]
    if mags:
        lo, hi = min(m for _, m in mags), max(m for _, m in mags)
        out.append(
            f"**Magnitudes.** Our one-step RMSE phys is {lo:.2f}x to {hi:.2f}x Table I's for the "
            "rows both have. Different simulator (MuJoCo, not IsaacGym), a pretrained policy "
            "instead of the authors', velocities in the heading frame, 50 Hz logs with the "
            "command averaged over each model step (docs/dataset.md); the paper's noise sources "
            "and command ranges are not known exactly."
        )
    blown = [(lbl, _final(curves, lbl)) for lbl in curves if lbl.startswith("Koopman")]
    blown = [(lbl, v) for lbl, v in blown if v is not None and int12 and v > 3 * int12]
    if blown:
        blown.sort(key=lambda t: -t[1])
        worst = ", ".join(f"{lbl} {v:.2f} m" for lbl, v in blown[:4])
        out.append(
            f"**Divergent rollouts.** {len(blown)} paper-dictionary models end the 12 steps more "
            f"than 3x the Integrator's error off (worst: {worst}). Spectral clipping keeps the "
            "eigenvalues of A inside the unit circle (no exponential blow-up), which does not "
            "stop a biased prediction from accumulating."
            + (" The worst are trig dictionaries, plausibly because sin/cos of the pose "
               "entries meet values at rollout time that the window-frame training data rarely "
               "contain (not verified further)."
               if sum("Trig" in lbl for lbl, _ in blown[:4]) >= 3 else "")
        )
    out.append(
        "**The SE(2)-structured model** (not in the paper) lifts only the heading-independent "
        "part ([vx, vy, wz] and the phase clock) and composes the pose exactly "
        "(docs/models.md), so what it learns at one heading holds at every heading."
    )
    return out


def markdown(report: dict[str, Any], bar: dict[str, Any]) -> str:
    """The whole report as markdown (PNG links relative to the report)."""
    ds = report["dataset"]
    col = ds.get("collection") or {}
    req = report["sweep"]["request"]
    lines = [
        "# Prediction benchmark (paper Table I, Fig. 4, Fig. 5)",
        "",
        f"Dataset: {ds['logs']} logs from `{ds['dir']}`"
        + (f" ({col.get('trajectories')} trajectories, {col.get('logged_s', 0) / 3600:.2f} "
           f"robot-hours logged, {col.get('falls')} falls)" if col else "")
        + f". Sweep `{report['sweep']['job_id']}` on {report['server']}: "
        + ", ".join(f"{k}={json.dumps(v)}" for k, v in req.items())
        + ". Split by trajectory (validation_fraction of the logs held out).",
        "",
        f"Command: `{report['config'].get('command')}`",
        "",
        "## Bar for the structured model (12-step RMSE pos on held-out trajectories)",
        "",
    ]
    if bar["checks"]:
        lines.append(f"Model: {bar['model']}. Overall: **{'PASS' if bar['pass'] else 'FAIL'}**.")
        lines.append("")
        lines.append("| check | value (m) | limit (m) | result |")
        lines.append("|---|---|---|---|")
        for c in bar["checks"]:
            lines.append(f"| {c['check']} | {c['value']:.4f} | {c['limit']:.4f} | "
                         f"{'pass' if c['pass'] else 'FAIL'} |")
    else:
        lines.append("The structured model is not in this sweep: not checked.")
    lines += [
        "",
        "## One-step prediction error (Table I layout; validation trajectories)",
        "",
        "Rows sorted by RMSE phys within each group; *paper* rows are Table I's numbers "
        "(paper's \"Linear\"/\"MLP\" = our NP variants). Lift dim counts the commands, as "
        "Table I. The last column is our 12-step position error (paper: section VI-B text). "
        "Train time is what the service reports per model: for the closed-form families it "
        "includes the one shared pass that accumulates the sums of the largest dictionary "
        f"({_shared(report)}), after which each grid point is a solve.",
        "",
        one_step_table(report["leaderboard"]),
        "",
        "## 12-step rollouts (Fig. 4)",
        "",
        "![rollout](rollout.png)",
        "",
        "Mean over held-out windows, band = +-1 std of the per-window RMS error; log scale.",
        "",
        "| model | RMSE phys @12 | paper | RMSE pos @12 (m) | paper |",
        "|---|---|---|---|---|",
    ]
    for label in report["plotted"]:
        c = report["curves"].get(label) or {}
        if not c.get("rollout_rmse_pos"):
            continue
        lines.append(
            f"| {label} | {_fmt(_final(report['curves'], label, 'rollout_rmse_phys'))} | "
            f"{_fmt(PAPER_12STEP_PHYS.get(label))} | {_fmt(_final(report['curves'], label))} | "
            f"{_fmt(PAPER_12STEP_POS.get(label))} |"
        )
    cc = report["constant_command"]
    cmd = cc["command"]
    lines += [
        "",
        "## Held-out constant-command trajectory (Fig. 5)",
        "",
        f"One fresh trajectory (seed {cmd['seed']}, not a dataset seed): {cmd['settle_s']} s of "
        f"zero command, then vx={cmd['vx']}, vy={cmd['vy']}, wz={cmd['wz']} held for "
        f"{cmd['duration_s']} s. Each model rolled out {cc['steps']} steps from the state at the "
        "command's start via `POST /v1/models/{id}/predict`.",
        "",
        "![constant command](constant_command.png)",
        "",
        "| model | position error after 1 / 4 / 8 / 12 steps (m) |",
        "|---|---|",
    ]
    for label, m in cc["models"].items():
        e = m["pos_error"]
        pick = [e[i] for i in (1, 4, 8, 12) if i < len(e)]
        lines.append(f"| {label} | " + " / ".join(f"{v:.3f}" for v in pick) + " |")
    lines += ["", "## Differences from the paper", ""]
    lines += [f"- {f}" for f in findings(report)]
    lines.append("")
    return "\n".join(lines)


def write_report(report: dict[str, Any], out: str | Path) -> dict[str, Any]:
    """Write report.json, report.md, rollout.png and constant_command.png; return the bar."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    bar = check_bar(report)
    report["bar"] = bar
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    plot_rollout(report, out / "rollout.png")
    plot_constant(report, out / "constant_command.png")
    (out / "report.md").write_text(markdown(report, bar))
    return bar
