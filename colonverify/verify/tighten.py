"""LP bound tightening: pre-activation bounds from the triangle relaxation of earlier layers (Tjeng 2019).

Each bound comes from HiGHS's row multipliers via ``Compiled.lower_bound`` over the ORIGINAL coefficients
(sound for any multipliers), never from its optimum; the SMT engine takes these bounds as facts.
"""

from __future__ import annotations

import numpy as np

from colonverify.bounds import LayerBounds, bounds
from colonverify.bounds.interval import affine_interval
from colonverify.network import Network
from colonverify.properties.property import Box
from colonverify.verify.common import Deadline
from colonverify.verify.encoding import LinearModel, encode_hidden, highs, new_solver


def tightened_bounds(net: Network, box: Box, deadline: Deadline, share: float = 0.3) -> LayerBounds:
    """Bounds of ``net`` over ``box``: symbolic and interval, then LP-tightened in ``share`` of the time."""
    lb = bounds(net, box)
    budget = Deadline(deadline.left() * share)
    pre = [(np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)) for lo, hi in lb.pre]
    hp = highs()
    for l in range(1, len(net.layers) - 1):
        lo, hi = pre[l]
        unstable = np.flatnonzero((lo < 0) & (hi > 0))
        if unstable.size == 0:
            continue
        if budget.expired():
            break
        model = LinearModel()
        prev = encode_hidden(model, net.layers[:l], box, LayerBounds(tuple(pre[: l + 1])), exact=False)
        compiled = model.compile({}, maximize=False)
        solver = new_solver(budget.left())
        solver.passModel(compiled.lp)
        n_col = len(model.col_lo)
        layer = net.layers[l]
        for j in unstable:
            for sign in (1.0, -1.0):  # min of W_j h, then min of -W_j h (its max)
                if budget.expired():
                    break
                cost = np.zeros(n_col)
                for c, w in zip(prev, layer.W[j]):
                    cost[c] += sign * w
                scaled, unit = compiled.scaled_cost(cost)
                solver.changeColsCost(n_col, np.arange(n_col, dtype=np.int32), scaled)
                solver.changeObjectiveSense(hp.ObjSense.kMinimize)
                solver.setOptionValue("time_limit", max(budget.left(), 1e-3))
                solver.run()
                if solver.getModelStatus() != hp.HighsModelStatus.kOptimal:
                    continue
                solution = solver.getSolution()
                if not solution.dual_valid:
                    continue
                # HiGHS's multipliers of the scaled rows, in the original rows' units (either sign
                # convention gives a valid bound: take the better)
                y = np.asarray(solution.row_dual, dtype=np.float64) * unit / compiled.row_scale
                v = max(compiled.lower_bound(cost, y), compiled.lower_bound(cost, -y))
                if not np.isfinite(v):
                    continue
                b_j = sign * float(layer.b[j])
                v = v + b_j - 4 * np.finfo(np.float64).eps * (abs(v) + abs(b_j))  # with its rounding
                if sign > 0:
                    lo[j] = max(lo[j], v)
                else:
                    hi[j] = min(hi[j], -v)
        # later layers: keep the tighter of their own bounds and the interval image of the new ones
        for k in range(l + 1, len(net.layers)):
            h_lo, h_hi = np.maximum(pre[k - 1][0], 0.0), np.maximum(pre[k - 1][1], 0.0)
            z_lo, z_hi = affine_interval(net.layers[k].W, net.layers[k].b, h_lo, h_hi)
            pre[k] = (np.maximum(pre[k][0], z_lo), np.minimum(pre[k][1], z_hi))
    return LayerBounds(tuple(pre))
