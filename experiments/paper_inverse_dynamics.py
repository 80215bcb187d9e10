"""Reproduce the paper's inverse-dynamics results along Eq. 41 and Eq. 42.

For each path (Eq. 41: the Simscape verification motion of Fig. 7-8; Eq. 42: the
motion of Fig. 9-12), compute the actuator efforts with both formulations (virtual
work, Eq. 40; Euler-Lagrange with multipliers, Eq. 30), and write to ``--output``:

* ``inverse_dynamics_<path>.csv``: t, Xa, efforts (virtual work), the EL-minus-VW
  difference of each effort, and the 18 reactions lam1..lam18;
* ``efforts_<path>.png``: the six efforts over time, both formulations (Fig. 7 style);
* ``agreement_<path>.png``: the worst effort's |EL - VW| in % of its peak (Fig. 8's unit)
  over time;
* ``inverse_dynamics_summary.json``: peaks and agreement per path and effort.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np

import ctjax
from ctjax.io import atomic_path, write_table
from ctjax.plots.inverse_dynamics import plot_agreement, plot_efforts
from ctjax.trajectories import sample

EFFORTS = ("T1", "T2", "T3", "F1", "F2", "F3")


def run_path(params: ctjax.Params, path: str, t: np.ndarray, out: Path) -> dict:
    s = sample(path, t)
    res = {m: ctjax.inverse_dynamics_path(params, s.xa, s.xad, s.xadd, m) for m in ctjax.METHODS}
    vw, el = res["virtual-work"], res["lagrange"]
    for m, r in res.items():
        r_ok = np.asarray(r.converged)
        if not r_ok.all():
            raise RuntimeError(f"{path} ({m}): kinematics failed at t = {t[np.argmin(r_ok)]:.3f} s")
    eff = np.asarray(vw.efforts)
    diff = np.asarray(el.efforts) - eff
    peak = np.abs(eff).max(axis=0)
    cols = {"t": t}
    cols.update({n: np.asarray(s.xa)[:, i] for i, n in enumerate(ctjax.ACTIVE_NAMES)})
    cols.update({n: eff[:, i] for i, n in enumerate(EFFORTS)})
    cols.update({f"{n}_el_minus_vw": diff[:, i] for i, n in enumerate(EFFORTS)})
    lam = np.asarray(vw.lam)
    cols.update({f"lam{k + 1}": lam[:, k] for k in range(18)})
    write_table(out / f"inverse_dynamics_{path}.csv", cols)
    label = {"eq41": "Eq. 41 (paper Fig. 7)", "eq42": "Eq. 42 (paper Fig. 12)"}[path]
    plot_efforts(out / f"efforts_{path}.png", t,
                 {"virtual work (Eq. 40)": eff, "Euler-Lagrange (Eq. 30)": np.asarray(el.efforts)},
                 f"Actuator efforts along {label}")
    plot_agreement(out / f"agreement_{path}.png", t, eff, {"|EL - VW|": np.asarray(el.efforts)},
                   f"Euler-Lagrange (Eq. 30) vs virtual work (Eq. 40) along {label}: "
                   "the worst effort, in % of its peak")
    return {
        "peak_abs": dict(zip(EFFORTS, peak.tolist(), strict=True)),
        "peak_T_Nm": float(peak[:3].max()),
        "peak_F_N": float(peak[3:].max()),
        "el_vs_vw_max_rel": dict(zip(EFFORTS, (np.abs(diff).max(0) / peak).tolist(), strict=True)),
        "loop_residual_max_m": float(np.asarray(vw.residual).max()),
        "max_cond_Jp": float(np.max(np.asarray(
            jax.jit(jax.vmap(lambda q: ctjax.singularity_measure(params, q)))(vw.q)))),
    }


def main(argv: list[str] | None = None) -> int:
    ctjax.configure()  # compilation cache, one XLA thread (ctjax/runtime.py)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", type=Path, required=True, help="results folder (created)")
    ap.add_argument("--params", type=Path, default=None, help="JSON/TOML parameter overrides")
    ap.add_argument("--dt", type=float, default=0.01, help="sample spacing, s (default 0.01)")
    ap.add_argument("--quick", action="store_true", help="coarser sampling (dt = 0.05 s)")
    args = ap.parse_args(argv)
    params = ctjax.Params.paper() if args.params is None else ctjax.Params.from_file(args.params)
    dt = 0.05 if args.quick else args.dt
    t = np.linspace(0.0, 10.0, int(round(10.0 / dt)) + 1)
    args.output.mkdir(parents=True, exist_ok=True)
    summary = {path: run_path(params, path, t, args.output) for path in ("eq41", "eq42")}
    with atomic_path(args.output / "inverse_dynamics_summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2))
    for path, s in summary.items():
        worst = max(s["el_vs_vw_max_rel"].values())
        print(f"{path}: peak |T| = {s['peak_T_Nm']:.4f} N m, peak |F| = {s['peak_F_N']:.4f} N, "
              f"EL vs VW max |diff|/peak = {worst:.2e}, max cond(J_p) = {s['max_cond_Jp']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
