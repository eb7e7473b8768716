"""Verification-guided training: a property loss, a counterexample buffer, and a repair loop.

The *property loss* drives the margin ``max_p min_k (b_k - A_k f(x))`` (``Property.margin``) of every
property region below ``-margin`` on box samples (half snapped to faces and corners), on a buffer of
counterexamples, and through the differentiable CROWN-IBP bound (Zhang et al., ICLR 2020) on sub-boxes.
``repair_policy`` alternates exact checks with updates on it plus a distillation loss to the policy's own
scores, until every property is proved or the budget ends.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
import torch
from torch import nn

from colonverify.env.baselines import NetworkPolicy, visited_observations
from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Network
from colonverify.properties.property import Property
from colonverify.train.certificate import PolicyCertificate, certified, exact_certificate
from colonverify.train.config import CertifyConfig
from colonverify.train.onnx_export import actor_to_network, export_onnx
from colonverify.train.patch import patch_until_proved
from colonverify.verify.attack import pgd


@dataclass
class _Term:
    """One region of one property, as torch tensors."""

    prop: int
    lo: torch.Tensor
    hi: torch.Tensor
    polys: list[tuple[torch.Tensor, torch.Tensor]]  # (A, b): unsafe iff A y <= b


def _terms(props: list[Property]) -> list[_Term]:
    f32 = partial(torch.tensor, dtype=torch.float32)
    return [
        _Term(i, f32(region.box.lo), f32(region.box.hi), [(f32(hs.A), f32(hs.b)) for hs in region.unsafe])
        for i, p in enumerate(props)
        for region in p.regions
    ]


def poly_margin(y: torch.Tensor, polys: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """``max_p min_k (b_k - A_k y)`` per row of ``y`` (N, m): >= 0 means the output is unsafe."""
    per = []
    for A, b in polys:
        if A.shape[0] == 0:
            per.append(torch.full(y.shape[:1], float("inf")))
        else:
            per.append((b - y @ A.T).min(dim=1).values)
    return torch.stack(per, dim=1).max(dim=1).values


def ibp_margin_upper(
    actor: nn.Sequential, lo: torch.Tensor, hi: torch.Tensor, polys: list[tuple[torch.Tensor, torch.Tensor]]
) -> torch.Tensor:
    """A sound, differentiable upper bound of the margin over each box ``[lo, hi]`` (B, n) by IBP, the last
    Linear folded with each polytope's slack map first (tighter than bounding the scores)."""
    linears, c, r, _ = _ibp_hidden(actor, lo, hi)
    per = [_ibp_slack_upper(linears[-1], c, r, A, b).min(dim=1).values for A, b in polys]
    return torch.stack(per, dim=1).max(dim=1).values


def _ibp_hidden(
    actor: nn.Sequential, lo: torch.Tensor, hi: torch.Tensor
) -> tuple[list[nn.Linear], torch.Tensor, torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]]]:
    """IBP through the hidden layers: the Linears, the last hidden layer's centre and radius, and every
    hidden pre-activation's (lower, upper) bounds."""
    linears = [m for m in actor if isinstance(m, nn.Linear)]
    if any(not isinstance(m, (nn.Linear, nn.ReLU)) for m in actor):
        raise TypeError("the bounds support Linear/ReLU actors only")
    c, r = (lo + hi) / 2, (hi - lo) / 2
    bounds = []
    for lin in linears[:-1]:
        zc, zr = c @ lin.weight.T + lin.bias, r @ lin.weight.abs().T
        bounds.append((zc - zr, zc + zr))
        l_, u_ = torch.relu(zc - zr), torch.relu(zc + zr)
        c, r = (l_ + u_) / 2, (u_ - l_) / 2
    return linears, c, r, bounds


def _ibp_slack_upper(
    last: nn.Linear, c: torch.Tensor, r: torch.Tensor, A: torch.Tensor, b: torch.Tensor
) -> torch.Tensor:
    """IBP upper bounds (B, K) of the slacks ``b - A (W h + bias)``, folded into the last layer first."""
    Ws = -A @ last.weight
    return c @ Ws.T + r @ Ws.abs().T + (b - A @ last.bias)


def relu_lines(lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``bounds.relu.relu_relaxation(lo, hi)`` in torch, differentiable: ``(up_slope, up_bias, low_slope)``.

    The numpy rule's lines (pinned to it by ``tests/train/test_relaxation_differential.py``): exact on a
    stable neuron (``lo >= 0``: slope 1, ``hi <= 0``: 0; ``lo = hi = 0`` counts as active), the chord above
    an unstable one and CROWN's adaptive lower slope, 1 where ``hi >= -lo`` (ties included), else 0.
    """
    unstable = (lo < 0) & (hi > 0)
    up_slope = torch.where(unstable, hi / torch.where(unstable, hi - lo, 1.0), (lo >= 0).float())
    up_bias = torch.where(unstable, -up_slope * lo, torch.zeros_like(lo))
    low_slope = torch.where(unstable, (hi >= -lo).float(), (lo >= 0).float())
    return up_slope, up_bias, low_slope


def crown_slack_upper(
    linears: list[nn.Linear],
    bounds: list[tuple[torch.Tensor, torch.Tensor]],
    c0: torch.Tensor,
    r0: torch.Tensor,
    A: torch.Tensor,
    b: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """CROWN upper bounds (B, K) of the slacks ``b - A f(x)`` over the boxes ``c0 +- r0`` given every hidden
    pre-activation's bounds, and the rows' input coefficients (B, K, n): one backward pass through
    ``relu_lines`` (a positive coefficient takes the upper line, a negative one the lower)."""
    last = linears[-1]
    # rows: slack_k = b_k - A_k (W h + bias); coefficients (B, K, width)
    lam = (-A @ last.weight).expand(c0.shape[0], -1, -1)
    const = (b - A @ last.bias).expand(c0.shape[0], -1)
    for i in range(len(linears) - 2, -1, -1):
        slope_up, icpt_up, slope_lo = relu_lines(*bounds[i])
        pos = lam.clamp_min(0)
        neg = lam.clamp_max(0)
        const = const + (pos * icpt_up[:, None, :]).sum(-1)
        lam = pos * slope_up[:, None, :] + neg * slope_lo[:, None, :]
        lin = linears[i]
        const = const + lam @ lin.bias
        lam = lam @ lin.weight
    ub = (lam @ c0[:, :, None]).squeeze(-1) + (lam.abs() @ r0[:, :, None]).squeeze(-1) + const
    return ub, lam


def crown_margin_upper(
    actor: nn.Sequential, lo: torch.Tensor, hi: torch.Tensor, polys: list[tuple[torch.Tensor, torch.Tensor]]
) -> torch.Tensor:
    """A sound, differentiable upper bound of the margin over each box (B, n) by CROWN-IBP (<= IBP's)."""
    return crown_margin_smear(actor, lo, hi, polys)[0]


def crown_margin_smear(
    actor: nn.Sequential, lo: torch.Tensor, hi: torch.Tensor, polys: list[tuple[torch.Tensor, torch.Tensor]]
) -> tuple[torch.Tensor, torch.Tensor]:
    """``crown_margin_upper`` and, per box and input, the binding row's ``|coefficient| x width`` (where to
    split the box to tighten the bound)."""
    linears, c, r, bounds = _ibp_hidden(actor, lo, hi)
    c0, r0 = (lo + hi) / 2, (hi - lo) / 2
    per, smears = [], []
    last = linears[-1]
    for A, b in polys:
        ub, lam = crown_slack_upper(linears, bounds, c0, r0, A, b)
        ub = torch.minimum(ub, _ibp_slack_upper(last, c, r, A, b))  # CROWN-IBP is not always tighter
        best, k = ub.min(dim=1)
        per.append(best)
        smears.append(lam[torch.arange(lam.shape[0]), k].abs() * r0)
    value, p_star = torch.stack(per, dim=1).max(dim=1)
    return value, torch.stack(smears, dim=1)[torch.arange(lo.shape[0]), p_star]


def frontier_boxes(
    actor: nn.Sequential, term: _Term, margin: float, max_boxes: int = 1024
) -> tuple[torch.Tensor, torch.Tensor, bool]:
    """Sub-boxes of a region whose CROWN bound is not yet below ``-margin``, bisected along the largest smear:
    none and ``True`` (proved), or the open ones and ``False`` once ``max_boxes`` boxes were bounded."""
    lo, hi = term.lo[None, :], term.hi[None, :]
    bounded = 0
    with torch.no_grad():
        while lo.shape[0]:
            ub, sm = crown_margin_smear(actor, lo, hi, term.polys)
            bounded += lo.shape[0]
            keep = ub > -margin
            lo, hi, sm = lo[keep], hi[keep], sm[keep]
            if lo.shape[0] == 0:
                break
            if bounded + 2 * lo.shape[0] > max_boxes:
                return lo, hi, False
            dim = sm.argmax(dim=1)
            rows = torch.arange(lo.shape[0])
            mid = (lo[rows, dim] + hi[rows, dim]) / 2
            left_hi, right_lo = hi.clone(), lo.clone()
            left_hi[rows, dim] = mid
            right_lo[rows, dim] = mid
            lo, hi = torch.cat([lo, right_lo]), torch.cat([left_hi, hi])
    return lo, hi, True  # no box left


@dataclass
class PropertyLoss:
    """The property loss of an actor, with its buffer and multiplier (one per training run)."""

    props: list[Property]
    cfg: CertifyConfig
    generator: torch.Generator
    terms: list[_Term] = field(init=False)
    buffer_x: list[torch.Tensor] = field(init=False)
    multiplier: float = field(init=False)
    last_violation: float = 0.0
    counterexamples_found: int = 0

    def __post_init__(self) -> None:
        self.terms = _terms(self.props)
        self.buffer_x = [torch.zeros((0, t.lo.shape[0])) for t in self.terms]
        self.frontier = [(t.lo[None, :][:0], t.hi[None, :][:0]) for t in self.terms]
        self.multiplier = self.cfg.coef

    def refresh_frontier(self, actor: nn.Sequential, max_boxes: int = 4096) -> bool:
        """Recompute, per region, the sub-boxes CROWN cannot yet bound below ``-margin``; all proved?"""
        done = True
        for i, t in enumerate(self.terms):
            lo, hi, ok = frontier_boxes(actor, t, self.cfg.margin, max_boxes)
            self.frontier[i] = (lo, hi)
            done &= ok
        return done

    def _samples(self, t: _Term) -> torch.Tensor:
        n, d, g = self.cfg.samples, t.lo.shape[0], self.generator
        u = torch.rand((n, d), generator=g)
        snap = torch.rand((n // 2, d), generator=g) < 0.5
        faces = (torch.rand((n // 2, d), generator=g) < 0.5).float()
        u[: n // 2] = torch.where(snap, faces, u[: n // 2])
        return t.lo + u * (t.hi - t.lo)

    def loss(self, actor: nn.Sequential) -> tuple[torch.Tensor, dict[str, float]]:
        """The weighted property loss on fresh samples, the buffer and IBP sub-boxes; and statistics."""
        delta = self.cfg.margin
        total = torch.zeros(())
        viol = n_points = 0
        for t, buf, (f_lo, f_hi) in zip(self.terms, self.buffer_x, self.frontier):
            X = self._samples(t)
            m = poly_margin(actor(X), t.polys)
            total = total + torch.relu(m + delta).mean()
            viol += int((m > -delta).sum())
            n_points += X.shape[0]
            if buf.shape[0]:  # counterexamples weigh as much as all the samples together
                mb = poly_margin(actor(buf), t.polys)
                total = total + torch.relu(mb + delta).mean()
            if f_lo.shape[0]:  # the boxes the bound cannot prove yet: push their proved margin down
                pick = torch.randint(0, f_lo.shape[0], (min(256, f_lo.shape[0]),), generator=self.generator)
                ub = crown_margin_upper(actor, f_lo[pick], f_hi[pick], t.polys)
                total = total + torch.relu(ub + delta).mean()
            if self.cfg.ibp_boxes > 0:
                k, d = self.cfg.ibp_boxes, t.lo.shape[0]
                side = (t.hi - t.lo) * self.cfg.ibp_width
                start = t.lo + torch.rand((k, d), generator=self.generator) * (t.hi - t.lo - side)
                lo_b, hi_b = start, start + side
                if buf.shape[0]:  # and a small box around each of the newest counterexamples
                    near = buf[:k]
                    r = (t.hi - t.lo) * self.cfg.ibp_width / 4
                    lo_b = torch.cat([lo_b, torch.maximum(near - r, t.lo)])
                    hi_b = torch.cat([hi_b, torch.minimum(near + r, t.hi)])
                ub = crown_margin_upper(actor, lo_b, hi_b, t.polys)
                total = total + torch.relu(ub + delta).mean()
        self.last_violation = viol / max(1, n_points)
        return self.multiplier * total / max(1, len(self.terms)), {"property_violation": self.last_violation}

    def update_multiplier(self) -> None:
        """Grow the weight while samples violate; relax towards ``coef`` when none does."""
        c = self.cfg
        if self.last_violation > 0:
            self.multiplier = min(c.multiplier_max, self.multiplier + c.multiplier_lr * self.last_violation)
        else:
            self.multiplier = max(c.coef, 0.95 * self.multiplier)

    def add_points(self, term: int, X: np.ndarray) -> None:
        """Put points of region ``term`` at the front of its buffer (the oldest fall off)."""
        if len(X) == 0:
            return
        t = torch.as_tensor(np.asarray(X, dtype=np.float32))
        self.buffer_x[term] = torch.cat([t, self.buffer_x[term]])[: self.cfg.buffer_size // len(self.terms)]

    def term_of(self, prop: int, x: np.ndarray) -> int:
        """The region of property ``prop`` whose box holds ``x`` (the nearest one, up to clipping)."""
        xt = torch.as_tensor(np.asarray(x, dtype=np.float32))
        cands = [(k, t) for k, t in enumerate(self.terms) if t.prop == prop]
        gaps = [float((torch.relu(t.lo - xt) + torch.relu(xt - t.hi)).max()) for _, t in cands]
        return cands[int(np.argmin(gaps))][0]

    def add_neighbourhood(self, term: int, x: np.ndarray, rng: np.random.Generator, n: int = 32) -> None:
        """A counterexample and ``n`` jittered copies around it (a violation is rarely a single point)."""
        t = self.terms[term]
        lo, hi = t.lo.double().numpy(), t.hi.double().numpy()
        r = (hi - lo) * self.cfg.ibp_width / 2
        X = np.clip(x + rng.uniform(-r, r, (n, x.shape[0])), lo, hi)
        self.add_points(term, np.vstack([x[None, :], X]))

    def falsify(self, actor: nn.Sequential, rng: np.random.Generator) -> int:
        """Search the current actor for violations and near misses (margin above ``-margin``, by gradient
        ascent from ``falsify_starts`` random points per region); add them to the buffer; return the count."""
        net = actor_to_network(actor)
        found = 0
        for i, t in enumerate(self.terms):
            lo, hi = t.lo.double().numpy(), t.hi.double().numpy()
            keep = []
            for A, b in t.polys:
                folded = net.then(-A.double().numpy(), b.double().numpy())
                groups = (tuple(range(A.shape[0])),)
                X0 = rng.uniform(lo, hi, (self.cfg.falsify_starts, lo.shape[0]))
                L, H = np.broadcast_to(lo, X0.shape), np.broadcast_to(hi, X0.shape)
                X, m = pgd(folded, groups, X0, L, H, 20)
                keep.append(X[m > -self.cfg.margin])
            pts = np.vstack(keep) if keep else np.zeros((0, lo.shape[0]))
            self.add_points(i, pts)
            found += len(pts)
        self.counterexamples_found += found
        return found


QUICK_CHECK_S = 2.0
"""``exact_certificate``'s ``quick`` in ``train --certify``: a violated property is found within it, so the
full timeout of another does not hold that policy up (benchmarks/README.md)."""


ExportCheck = Callable[[nn.Sequential], PolicyCertificate]
"""``export_check(actor)``: export the actor and return the exact certificate of the written file."""


@dataclass
class RepairResult:
    """What ``repair_policy`` did: the rounds run and the last certificate."""

    rounds: int
    certificate: PolicyCertificate

    @property
    def certified(self) -> bool:
        return self.certificate.certified


def repair_policy(
    actor: nn.Sequential, props: list[Property], cfg: CertifyConfig, anchor_obs: np.ndarray, seed: int,
    export_check: ExportCheck, loss: PropertyLoss | None = None, initial: PolicyCertificate | None = None,
    on_round: Callable[[int], None] | None = None,
) -> RepairResult:  # fmt: skip
    """Make ``actor`` satisfy ``props`` while keeping its scores on ``anchor_obs``; edits ``actor`` in place.
    Rounds of counterexamples and ``train_steps`` until ``export_check(actor)`` proves every property."""
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    loss = loss or PropertyLoss(props, cfg, gen)
    obs = torch.as_tensor(np.asarray(anchor_obs, dtype=np.float32))
    with torch.no_grad():
        target = actor(obs).clone()
    opt = torch.optim.Adam(actor.parameters(), lr=cfg.repair_lr)

    def train_steps() -> None:
        """``repair_steps`` Adam steps on distillation to the ``target`` scores plus the property loss."""
        for _ in range(cfg.repair_steps):
            idx = torch.randint(0, obs.shape[0], (min(1024, obs.shape[0]),), generator=gen)
            distill = logit_distillation(actor(obs[idx]), target[idx])
            prop_loss, _ = loss.loss(actor)
            opt.zero_grad()
            (distill + prop_loss).backward()
            nn.utils.clip_grad_norm_(actor.parameters(), 1.0)
            opt.step()

    cert = initial if initial is not None else export_check(actor)
    rounds = 0
    while not certified(cert) and rounds < cfg.repair_rounds:
        rounds += 1
        if on_round is not None:
            on_round(rounds)
        loss.falsify(actor, rng)
        loss.refresh_frontier(actor)
        # the exact check's counterexamples last, so they sit at the front of the buffer (and get IBP boxes)
        for i, c in enumerate(cert.entries):
            if c.counterexample is not None:
                x = np.asarray(c.counterexample)
                loss.add_neighbourhood(loss.term_of(i, x), x, rng)
        # a penalty method: every round the exact check still fails doubles the property loss's weight
        loss.multiplier = min(cfg.multiplier_max, max(loss.multiplier, cfg.coef) * 2.0 ** min(rounds, 6))
        train_steps()
        cert = export_check(actor)
    # polish: with a proof in hand, pull the actions back towards the targets under a light property loss,
    # and keep the result only if it is still proved (else the last proved weights are restored)
    for _ in range(cfg.polish_rounds if certified(cert) and rounds > 0 else 0):
        saved = {k: v.clone() for k, v in actor.state_dict().items()}
        loss.multiplier = cfg.coef
        train_steps()
        polished = export_check(actor)
        if not certified(polished):
            actor.load_state_dict(saved)
            export_check(actor)  # the exported file is the proved one again
            break
        cert = polished
    return RepairResult(rounds, cert)


def logit_distillation(scores: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Squared distance between centred score vectors (N, m): zero exactly when the scores match up to a
    constant, so it pulls nothing while the policy is unchanged (not cross-entropy: benchmarks/README.md)."""
    d = (scores - scores.mean(dim=1, keepdim=True)) - (target - target.mean(dim=1, keepdim=True))
    return d.pow(2).sum(dim=1).mean()


CertifyProgress = Callable[[str, int, int], None]
"""``progress(phase, done, total)`` of ``certify_exported``: ``"exact check"``, ``"round 2/8"``,
``"patching"``; ``done`` of ``total`` steps (``certify_steps``) are behind it."""


def certify_steps(cfg: CertifyConfig) -> int:
    """Steps ``certify_exported`` can take: the exact check, each repair round, the patch fallback."""
    return 1 + cfg.repair_rounds + (1 if cfg.patch_fallback else 0)


def certify_exported(
    result: Any, config: Any, onnx_path: Any, progress: CertifyProgress | None = None
) -> tuple[dict[str, Any], Network]:
    """``train --certify``'s last step: exact check of the exported file, repair rounds, then local patches,
    while not proved; the sidecar fields and the Network of the final exported file."""
    cfg: CertifyConfig = config.certify
    props = config.property_list()
    t0 = time.perf_counter()
    total = certify_steps(cfg)
    spent = {"exact_check": 0.0, "repair": 0.0, "repair_checks": 0.0, "patch": 0.0, "proof_check": 0.0}

    def say(phase: str, done: int) -> None:
        if progress is not None:
            progress(phase, done, total)

    def check(model: Any, phase: str) -> PolicyCertificate:
        t = time.perf_counter()
        cert = exact_certificate(model, props, cfg.check_timeout, quick=QUICK_CHECK_S)
        spent[phase] += time.perf_counter() - t
        spent["proof_check"] += sum(c.proof_check_s or 0.0 for c in cert.entries)
        return cert

    def export_check(a: nn.Sequential) -> PolicyCertificate:
        export_onnx(a, onnx_path)
        return check(load_model(onnx_path), "repair_checks")

    say("exact check", 0)
    cert = check(load_model(onnx_path), "exact_check")
    rounds = 0
    if not certified(cert) and cfg.repair_rounds > 0:
        t = time.perf_counter()
        policy = NetworkPolicy(load_model(onnx_path).network)
        anchors = visited_observations(policy, config.colon, 8192, seed=config.seed + 1)
        rep = repair_policy(
            result.agent.actor, props, cfg, anchors, config.seed, export_check, loss=result.property_loss,
            initial=cert, on_round=lambda r: say(f"round {r}/{cfg.repair_rounds}", r),
        )  # fmt: skip
        cert, rounds = rep.certificate, rep.rounds
        spent["repair"] += time.perf_counter() - t - spent["repair_checks"]
    patches = 0
    if not certified(cert) and cfg.patch_fallback:
        say("patching", total - 1)
        t = time.perf_counter()
        cert, patches = _patch_exported(
            onnx_path, props, cert, cfg.check_timeout, lambda m: check(m, "patch")
        )
        spent["patch"] = time.perf_counter() - t  # with its checks
    fields = {
        "certified": certified(cert),
        "certificate": cert.to_json(),
        "repair_rounds": rounds,
        "patched": patches > 0,
        "patches": patches,
        "certify_time_s": round(time.perf_counter() - t0, 3),
        "certify_times_s": {k: round(v, 3) for k, v in spent.items()},
    }
    return fields, load_model(onnx_path).network


def _patch_exported(
    onnx_path: Any, props: list[Property], cert: PolicyCertificate, timeout: float,
    check: Callable[[Any], PolicyCertificate] | None = None,
) -> tuple[PolicyCertificate, int]:  # fmt: skip
    """Replace the exported file by its locally patched version if the exact check (``check``, default
    ``exact_certificate``) proves that one; the certificate kept and its patches (0: unpatched)."""
    net = load_model(onnx_path).network
    exact = check or (lambda model: exact_certificate(model, props, timeout))

    def write_check(candidate: Network) -> PolicyCertificate:
        save_onnx(candidate, onnx_path)
        return exact(load_model(onnx_path))

    _, patched, _, n_patches = patch_until_proved(net, props, cert, write_check)
    if certified(patched):
        return patched, n_patches
    save_onnx(net, onnx_path)  # not proved either: the unpatched policy stays, marked uncertified
    return cert, 0
