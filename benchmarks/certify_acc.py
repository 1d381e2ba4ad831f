"""Certified Assumption 2 (``control_sharing``) on the seed's ACC: volume decided, boxes, time, edge.

Region: ``v_f in [0, 40]``, ``v_l in [0, 40]`` m/s, ``D in [0, 200]`` m (acc_seed_4_2's defaults).
Printed:

- the certify run's volume fractions (decided / proved / vacuous / refuted / undecided),
  boxes evaluated and seconds;
- the refuted region against the analytic edge. With ``h_s = tau v_f - D``:
  ``L_f h_s = tau (-F_r(v_f)/M) - (v_l - v_f)``, ``L_g h_s = tau/M > 0``, so the best input
  is ``u = -u_max`` and on ``h_s = 0`` the condition fails iff
  ``v_f - v_l >= tau (F_r(v_f) + u_max) / M``, i.e. below the curve
  ``v_l*(v_f) = v_f - tau (F_r(v_f) + u_max) / M`` (``D = tau v_f``). Reported: that every
  refuted box lies below the curve (soundness margin >= 0), the largest distance from a point
  of the curve (on ``h_s = 0``) to the nearest refuted box, Chebyshev per coordinate in units
  of the final box widths (target <= 1; "interior": curve points at least two final widths
  from the region's faces, where the refuted side is not cut off by ``v_l >= 0`` or
  ``v_f <= 40``; and the points within ``CORNER_BAND`` of those faces apart), the other
  direction (from the refuted region's edge on ``D = tau v_f`` to the curve), and the
  vertical gap ``v_l*(v_f) - edge(v_f)`` on the plane ``D = tau v_f`` (median, 95th
  percentile: a column can miss a box that straddles the plane only beside it);

  **Final box width**, two readings. Branch and bound splits every undecided box down to
  ``finest_width`` (relative; ``min_width / 2**refine``), then splits the undecided boxes that
  touch a face of the region ``face_refine`` more times (to ``face_width``): where the curve
  meets ``v_l = 0`` (``v_f ~ 4.49``) or ``v_f = 40`` the refuted side is a sliver that no box
  of ``finest_width`` fits into, so without that the refuted region stopped 1.2 (2^-8) to 1.6
  (2^-10) widths short of the curve there. *Nominal*: the width every box along the edge was
  split to, the undecided boxes' largest per coordinate (``finest_width`` times the region's
  side when the levels ran to the end), the reading of the target used here. *Smallest per coordinate*: the
  smallest refuted / undecided box per coordinate (the reading before face refinement, when
  the two agreed); now it is the face boxes' width, 2**face_refine times smaller, so in its
  units every figure grows by about that factor although no box along the edge changed. With
  boxes of one width ``w`` everywhere the corners read about 1 or more, by geometry: at ``v_f = 40``
  a refuted box's top is at most ``v_l*(40 - w)``, ``s w`` below the curve (``s = dv_l*/dv_f
  ~ 0.97``), plus the grid's offset up to ``w``; at ``v_l = 0`` it starts at least ``w / s``
  past the curve's root, plus the offset. Boxes finer at the faces meet it in units of the
  edge's boxes, never in units of the finest box.
- the sampled check's counterexamples (``--sampled FILE``: a ``verify`` JSON such as
  ``ptzcbf-bench verify --method pt_zcbf --scenario acc_seed_4_2 --property control_sharing
  --out /tmp/cs.json``; without it the sampled check runs here) and 2,000 random failing
  boundary points: each must lie in a refuted (or undecided) box, never a proved one.

Usage: ``python benchmarks/certify_acc.py [--min-width 0.0009765625] [--budget-s 60] [--sampled /tmp/cs.json]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import time

import numpy as np

from ptzcbf_bench import registry
from ptzcbf_bench.verify.certify import REFUTED, branch_and_bound, parse_box, region_of
from ptzcbf_bench.verify.certify_sharing import sharing_decider
from ptzcbf_bench.verify.context import CheckContext

BOX = ["v_f=0:40", "v_l=0:40", "D=0:200"]
CORNER_BAND = 0.05
"""m/s: the curve points this close to the faces ``v_l = 0`` / ``v_f = 40`` are reported apart."""


def edge_curve(case):
    """``v_l*(v_f)`` of the case's parameters (vectorised)."""
    p, ex = case.system.params, case.spec.extras
    M, tau, u_max = p["M"], ex["tau_d"], ex["u_max"]

    def v_l_star(v_f):
        return v_f - tau * (p["f0"] + p["f1"] * v_f + p["f2"] * v_f * v_f + u_max) / M

    return v_l_star, tau


def in_boxes(x, lo, hi):
    return bool(np.any(np.all((lo <= x) & (x <= hi), axis=1)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--min-width", type=float, default=2.0**-10)
    ap.add_argument("--budget-s", type=float, default=60.0)
    ap.add_argument("--sampled", default=None, help="a verify JSON with the sampled control_sharing verdict")
    args = ap.parse_args()
    reg = registry()
    ctx = CheckContext("pt_zcbf", "acc_seed_4_2", reg=reg)
    case = ctx.case()
    region = region_of(case.system.state_names, ctx.box.lower, ctx.box.upper, parse_box(BOX))
    t0, c0 = time.perf_counter(), time.process_time()
    res = branch_and_bound(
        region, sharing_decider(case.system, case.spec), min_width=args.min_width, budget_s=args.budget_s
    )
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    d = res.to_dict()
    print(f"region {dict(zip(region.names, zip(region.lower, region.upper)))}, min width {args.min_width:g} (relative)")
    print(
        f"decided {d['decided_fraction']:.4%} (proved {d['proved_fraction']:.4%}, of it vacuous "
        f"{d['vacuous_fraction']:.4%}; refuted {d['refuted_fraction']:.4%}); undecided {d['undecided_fraction']:.5%}"
    )
    print(
        f"boxes {res.boxes} (counts {d['counts']}), {wall:.2f} s ({cpu:.2f} s CPU), "
        f"budget exhausted: {res.budget_exhausted}"
    )
    rlo, rhi = res.boxes_of(REFUTED)
    ulo, uhi = res.boxes_of("undecided")
    v_l_star, tau = edge_curve(case)
    # soundness: v_l* increases with v_f, so a box lies below the curve iff hi_vl <= v_l*(lo_vf)
    margin = float(np.min(v_l_star(rlo[:, 0]) - rhi[:, 1])) if len(rlo) else float("nan")
    print(f"refuted boxes {len(rlo)}; soundness margin min(v_l*(lo_vf) - hi_vl) = {margin:.4g} m/s (must be >= 0)")
    nominal = np.max(uhi - ulo, axis=0)  # = finest_width * span when the refinement levels ran to the end
    smallest = np.min(np.vstack([uhi - ulo, rhi - rlo]), axis=0)
    print(
        f"final box widths (v_f, v_l, D): nominal {_w(nominal)} (the undecided boxes' largest; finest_width "
        f"{res.finest_width:g} of the region, refinement cut short by the budget: {res.refine_stopped}); smallest "
        f"per coordinate {_w(smallest)} (face_width {res.face_width:g}: the face refinement's boxes)"
    )
    vf = np.linspace(0.0, 40.0, 4001)
    vl = v_l_star(vf)
    on = (vl > 0) & (vl < 40)
    pts = np.column_stack([vf[on], vl[on], tau * vf[on]])
    inner = (pts[:, 1] >= 2 * nominal[1]) & (pts[:, 0] <= 40.0 - 2 * nominal[0])
    near_a, near_b = pts[:, 1] < CORNER_BAND, pts[:, 0] > 40.0 - CORNER_BAND
    for label, fine in (("nominal", nominal), ("smallest per coordinate", smallest)):
        dist = _curve_to_boxes(pts, rlo, rhi, fine)
        print(
            f"edge: distance from the curve to the refuted region, in final box widths ({label}): interior max "
            f"{dist[inner].max():.3f} ({int(inner.sum())} points), all max {dist.max():.3f} ({len(pts)} points; "
            f"target <= 1); within {CORNER_BAND} m/s of the corners v_l* = 0 / v_f = 40: "
            f"{dist[near_a].max():.3f} / {dist[near_b].max():.3f}"
        )
    back, n_back = _edge_to_curve(rlo, rhi, v_l_star, tau, nominal)
    print(
        f"edge: the other direction, from the refuted region's edge on D = tau v_f to the curve: max {back:.3f} "
        f"nominal widths ({n_back} edge points, interior)"
    )
    gaps_a = np.asarray(_vertical_gaps(pts, rlo, rhi))
    print(
        f"vertical gap v_l*(v_f) - edge(v_f) on D = tau v_f, interior: median {float(np.median(gaps_a[inner])):.4f}, "
        f"95th percentile {float(np.percentile(gaps_a[inner], 95)):.4f} m/s (nominal v_l width {nominal[1]:.4f})"
    )
    sampled = _sampled(args.sampled, reg)
    where = []
    for x in sampled:
        inside = bool(np.all((region.lower <= x) & (x <= region.upper)))
        kind = "refuted" if in_boxes(x, rlo, rhi) else "undecided" if in_boxes(x, ulo, uhi) else "proved (!)"
        where.append(f"{np.round(x, 3).tolist()}: {kind if inside else 'outside the region'}")
    print(f"sampled counterexamples {len(sampled)}: {where}")
    rng = np.random.default_rng(1)
    X = np.column_stack([rng.uniform(0, 40, 20000), rng.uniform(0, 40, 20000)])
    X = X[X[:, 1] <= v_l_star(X[:, 0])][:2000]
    X = np.column_stack([X, tau * X[:, 0]])
    kinds = [("refuted" if in_boxes(x, rlo, rhi) else "undecided" if in_boxes(x, ulo, uhi) else "proved") for x in X]
    print(
        f"random failing boundary points {len(X)}: refuted {kinds.count('refuted')}, undecided "
        f"{kinds.count('undecided')}, proved {kinds.count('proved')} (must be 0)"
    )


def _w(widths):
    return tuple(round(float(w), 5) for w in widths)


def _curve_to_boxes(pts, lo, hi, fine):
    """Per curve point, the Chebyshev distance to the nearest box in units of ``fine`` (per coordinate)."""
    out = np.empty(len(pts))
    for i, p in enumerate(pts):
        dd = np.maximum(np.maximum(lo - p, p - hi), 0.0) / fine
        out[i] = float(np.min(np.max(dd, axis=1)))
    return out


def _vertical_gaps(pts, rlo, rhi):
    gaps = []
    for p in pts:
        col = np.all((rlo[:, [0, 2]] <= p[[0, 2]]) & (p[[0, 2]] <= rhi[:, [0, 2]]), axis=1)
        gaps.append(float(p[1] - np.max(rhi[col, 1])) if np.any(col) else float("inf"))
    return gaps


def _edge_to_curve(rlo, rhi, v_l_star, tau, fine):
    """The other direction: the refuted region's edge on ``D = tau v_f`` -> the curve, in ``fine`` units.

    Per ``v_f`` of a grid a quarter of a final width apart (the interior, ``v_l* >= 2`` widths and
    ``v_f <= 40 - 2`` widths), the edge is the top of the refuted boxes over ``(v_f, tau v_f)``,
    ``e``; its Chebyshev distance ``d`` to the increasing curve solves ``v_l*(v_f - d w_f) = e + d w_l``
    (the nearest curve point is up and to the left), found by bisection. Returns the largest ``d``.
    """
    vf = np.arange(0.0, 40.0, fine[0] / 4)
    vf = vf[(v_l_star(vf) >= 2 * fine[1]) & (vf <= 40.0 - 2 * fine[0])]
    tops = np.full(vf.shape, -np.inf)
    for k in range(0, len(rlo), 256):
        lo, hi = rlo[k : k + 256], rhi[k : k + 256]
        col = (lo[None, :, 0] <= vf[:, None]) & (vf[:, None] <= hi[None, :, 0])
        col &= (lo[None, :, 2] <= tau * vf[:, None]) & (tau * vf[:, None] <= hi[None, :, 2])
        tops = np.maximum(tops, np.max(np.where(col, hi[None, :, 1], -np.inf), axis=1))
    vf, e = vf[np.isfinite(tops)], tops[np.isfinite(tops)]
    a, b = np.zeros_like(e), np.maximum(v_l_star(vf) - e, 0.0) / fine[1]
    for _ in range(60):
        m = 0.5 * (a + b)
        below = v_l_star(vf - m * fine[0]) > e + m * fine[1]
        a, b = np.where(below, m, a), np.where(below, b, m)
    return float(np.max(b)), len(vf)


def _sampled(path, reg):
    """States of the sampled check's counterexample and worst example."""
    if path:
        with open(path) as fh:
            doc = json.load(fh)
        recs = [r for r in doc["verdicts"] if r["property"] == "control_sharing"]
        stats = [(r.get("counterexample") or {}, (r.get("statistics") or {}).get("worst") or {}) for r in recs]
    else:
        v = reg.get("properties", "control_sharing")("pt_zcbf", "acc_seed_4_2", settings="ci")
        ce = v.counterexample.to_dict() if v.counterexample is not None else {}
        stats = [(ce, v.statistics.get("worst") or {})]
    return [np.asarray(s["state"]) for pair in stats for s in pair if s.get("state") is not None]


if __name__ == "__main__":
    main()
