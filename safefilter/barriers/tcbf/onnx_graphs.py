"""The torch modules :mod:`~safefilter.barriers.tcbf.onnx_export` exports: values and exact Jacobians.

Three graphs, each a fixed function of fixed-size inputs with a dynamic batch dimension B:

==================  ==============================================================  ==========================
module              inputs → outputs                                                torch original
==================  ==============================================================  ==========================
:class:`TCBFGraph`  patch (B, R, C), u (B, 2)[, attitude (B, 2)] → h (B,)           :meth:`TCBF.forward`
:class:`TCBFJVP`    the same + patch_dot (B, 2, R, C)[, attitude_dot (B, 2, 2)]     h and ∂h/∂u along the
                    → h (B,), h_dot (B, 2)                                          given input tangents
:class:`DynJVP`     patch (B, R, C), roll_pitch (B, 2), u (B, 2)                    ``LearnedKinodynamic``
                    → delta (B, 6), delta_dot (B, 6, 2)                             ``Model.predict`` and
                                                                                    ∂delta/∂u
==================  ==============================================================  ==========================

The dynamics have one graph: their derivative costs a few small matrix products beside the
value (the convolutions see the patch of the current pose, which does not depend on u).

Jacobians by forward mode
-------------------------
The barrier needs ∂h_next/∂u, where u enters the T-CBF directly and through the patch and
attitude at the pose the dynamics predict. The ONNX barrier computes the tangents of the
patch (``patch_dot[:, k]`` = ∂patch/∂u_k, from the bilinear sampling's derivative in NumPy)
and of the attitude, and :class:`TCBFJVP` pushes them, together with the unit tangent e_k of
u, through the network in forward mode: two extra passes of the convolutions on the
tangents, no backward pass (which the exporter cannot translate: ``convolution_backward``
has no ONNX counterpart, and ``torch.func`` transforms do not export with a dynamic batch).
The forward-mode rules below are written by hand for the layer types the two networks use
(``Conv2d``, ``Linear``, the activations of :data:`~safefilter.barriers.tcbf.network.ACTIVATIONS`,
the FiLM and concat heads, clamps, ``nan_to_num``, the conservative minimum, the analytic
step's limits, arc and patch lookup) and follow torch's own derivative conventions where
they are a choice: a clamp passes the gradient at its bounds, a minimum splits it between
equal arguments, ``sinc`` has slope 0 at 0. Every export checks them against torch
autograd (:data:`~safefilter.barriers.tcbf.onnx_export.CHECK_TOLERANCE`). The primal values are
computed by the same layer calls as the torch modules' forward, so the value and Jacobian
graphs give the same h.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from safefilter.barriers.tcbf.network import TCBF, ConcatHead, FiLMHead
from safefilter.dynamics.learned.model import LearnedKinodynamicModel, _fill_unknown, _patch_lookup
from safefilter.errors import ConfigError

__all__ = ["TCBFGraph", "TCBFJVP", "DynJVP", "dual"]


def _activation_slope(module: nn.Module, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """d act(x)/dx for the activation modules of the networks (``y = act(x)``)."""
    if isinstance(module, nn.SiLU):
        s = torch.sigmoid(x)
        return s * (1.0 + x * (1.0 - s))
    if isinstance(module, nn.ReLU):
        return (y > 0).to(x.dtype)
    if isinstance(module, nn.ELU):
        return torch.where(x > 0, torch.ones_like(x), module.alpha * torch.exp(x))
    if isinstance(module, nn.Tanh):
        return 1.0 - y * y
    if isinstance(module, nn.Softplus):
        bx = x * module.beta
        return torch.where(bx > module.threshold, torch.ones_like(x), torch.sigmoid(bx))
    raise ConfigError(f"no forward-mode rule for the layer {type(module).__name__}")


def dual(module: nn.Module, x: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(module(x), tangent)`` for input ``x`` (B, ...) and K tangents ``t`` (B, K, ...)."""
    if isinstance(module, nn.Sequential):
        for layer in module:
            x, t = dual(layer, x, t)
        return x, t
    if isinstance(module, nn.Linear):
        return module(x), F.linear(t, module.weight)
    if isinstance(module, nn.Conv2d):
        K = t.shape[1]
        tt = F.conv2d(
            t.flatten(0, 1), module.weight, None, module.stride, module.padding, module.dilation, module.groups
        )
        return module(x), tt.unflatten(0, (-1, K))
    y = module(x)
    return y, t * _activation_slope(module, x, y).unsqueeze(1)


def _min_dual(a: torch.Tensor, b: torch.Tensor, ta: torch.Tensor, tb: torch.Tensor) -> torch.Tensor:
    """Tangent of ``minimum(a, b)`` (B,) with tangents (B, K): torch splits it between equal arguments."""
    a_, b_ = a.unsqueeze(1), b.unsqueeze(1)
    return torch.where(a_ == b_, 0.5 * (ta + tb), torch.where(a_ < b_, ta, tb))


def _clamp_mask(x: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """Where a clamp to [lo, hi] passes the gradient (bounds included, as torch)."""
    return ((x >= lo) & (x <= hi)).to(x.dtype)


class TCBFGraph(nn.Module):
    """:meth:`TCBF.forward` without its data-dependent subset: both passes of the conservative rule
    run on every row, a ``Where`` keeps the second only for rows with unknown cells."""

    def __init__(self, model: TCBF) -> None:
        super().__init__()
        self.model = model

    def forward(self, patch: torch.Tensor, u: torch.Tensor, attitude: torch.Tensor | None = None) -> torch.Tensor:
        cfg = self.model.config
        h = self.model._h(patch, u, attitude)
        if cfg.conservative_unknown:
            partly_unknown = torch.isnan(patch).flatten(1).any(dim=1)
            h_flat = self.model._h(torch.nan_to_num(patch, nan=cfg.ground_fill), u, attitude)
            h = torch.where(partly_unknown, torch.minimum(h, h_flat), h)
        if cfg.output_offset:
            h = h - cfg.output_offset
        return h


class TCBFJVP(TCBFGraph):
    """h and its derivative along two directions: u tangent e_k with the given patch (and attitude) tangents."""

    def _net_dual(
        self,
        patch: torch.Tensor,
        pdot: torch.Tensor,
        u: torch.Tensor,
        att: torch.Tensor | None,
        adot: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        m, cfg = self.model, self.model.config
        clip = cfg.height_clip
        mask = patch == patch
        known = torch.nan_to_num(patch, nan=cfg.unknown_fill * clip)
        pass_ = (mask & (known >= -clip) & (known <= clip)).to(patch.dtype).unsqueeze(1)
        x = m.normalize(patch)
        th = pdot * pass_ * (1.0 / clip)
        tx = torch.stack([th, torch.zeros_like(th)], dim=2)  # the mask channel has no tangent
        x, tx = dual(m.cnn, x, tx)
        feats, tf = dual(m.features, x.flatten(1), tx.flatten(2))
        scale = m.command_scale.to(u.dtype)
        eye = torch.eye(2, dtype=u.dtype).expand(u.shape[0], 2, 2)  # direction k: du = e_k
        enc_in, tin = u / scale, eye / scale
        if cfg.attitude_inputs:
            assert att is not None and adot is not None
            enc_in = torch.cat([enc_in, att / cfg.attitude_scale], dim=1)
            tin = torch.cat([tin, adot / cfg.attitude_scale], dim=2)
        enc, te = dual(m.encoder, enc_in, tin)
        head = m.head
        if isinstance(head, FiLMHead):
            film, tfilm = dual(head.film, enc, te)
            sc, sh = film.chunk(2, dim=-1)
            tsc, tsh = tfilm.chunk(2, dim=-1)
            z = torch.addcmul(sh, feats, sc)
            tz = tsh + tf * sc.unsqueeze(1) + feats.unsqueeze(1) * tsc
            a, ta = dual(head.act, z, tz)
        elif isinstance(head, ConcatHead):
            af, taf = dual(head.act, feats, tf)
            a, ta = torch.cat([af, enc], dim=-1), torch.cat([taf, te], dim=-1)
        else:  # pragma: no cover - HEADS has these two
            raise ConfigError(f"no forward-mode rule for the head {type(head).__name__}")
        out, tout = dual(head.mlp, a, ta)
        return out.squeeze(-1), tout.squeeze(-1)

    def forward(  # type: ignore[override]
        self,
        patch: torch.Tensor,
        u: torch.Tensor,
        third: torch.Tensor,
        fourth: torch.Tensor | None = None,
        fifth: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(patch, u, patch_dot)`` or, with attitude inputs, ``(patch, u, attitude, patch_dot, attitude_dot)``."""
        cfg = self.model.config
        if cfg.attitude_inputs:
            assert fourth is not None and fifth is not None
            att, pdot, adot = third, fourth, fifth
        else:
            att, pdot, adot = None, third, None
        h, th = self._net_dual(patch, pdot, u, att, adot)
        if cfg.conservative_unknown:
            unknown = torch.isnan(patch)
            filled = torch.nan_to_num(patch, nan=cfg.ground_fill)
            hf, thf = self._net_dual(filled, pdot * (~unknown).unsqueeze(1).to(pdot.dtype), u, att, adot)
            partly = unknown.flatten(1).any(dim=1)
            th = torch.where(partly.unsqueeze(1), _min_dual(h, hf, th, thf), th)
            h = torch.where(partly, torch.minimum(h, hf), h)
        if cfg.output_offset:
            h = h - cfg.output_offset
        return h, th


class DynJVP(nn.Module):
    """:meth:`LearnedKinodynamicModel.predict` and its Jacobian (B, 6, 2) in u (the patch and the
    roll and pitch of the current pose do not depend on u). The primal is computed once, with the
    model's own functions (:func:`analytic_on_patch`'s steps, the network's layers), and the tangents
    beside it."""

    def __init__(self, model: LearnedKinodynamicModel) -> None:
        super().__init__()
        self.model = model
        self.net = model.net

    def _limit_dual(
        self, v: torch.Tensor, w: torch.Tensor, tv: torch.Tensor, tw: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``kin.limit_command`` and its tangents (torch's clamp and minimum conventions)."""
        kin = self.model.kinematics
        r, beta = kin.robot, kin.soft_sharpness
        soft = kin.limit == "soft"

        def clip(x, tx, lo, hi, tlo, thi):
            if soft:
                s_lo = torch.sigmoid(beta * (x - lo)).unsqueeze(1)
                s_hi = torch.sigmoid(beta * (x - hi)).unsqueeze(1)
                return tlo + s_lo * (tx - tlo) - s_hi * (tx - thi)
            x_, lo_, hi_ = x.unsqueeze(1), lo.unsqueeze(1), hi.unsqueeze(1)
            inside = ((x_ >= lo_) & (x_ <= hi_)).to(x.dtype)
            return tx * inside + tlo * (x_ < lo_).to(x.dtype) + thi * (x_ > hi_).to(x.dtype)

        v_lim, w_lim = kin.limit_command(torch.stack([v, w], dim=-1)).unbind(-1)
        if kin.limit_speed:
            lo, hi = torch.full_like(v, r.v_min), torch.full_like(v, r.v_max)
            tv = clip(v, tv, lo, hi, torch.zeros_like(tv), torch.zeros_like(tv))
        k_lo, k_hi = kin.curvature_limits
        a, b = v_lim * k_lo, v_lim * k_hi
        ta, tb = tv * k_lo, tv * k_hi
        tlo, thi = _min_dual(a, b, ta, tb), _min_dual(-a, -b, -ta, -tb).neg()
        tw = clip(w, tw, torch.minimum(a, b), torch.maximum(a, b), tlo, thi)
        return v_lim, w_lim, tv, tw

    def _baseline(self, patch: torch.Tensor, pitch: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`analytic_on_patch` (B, 6) and its tangents (B, 2, 6) along e_v and e_ω."""
        kin, dt, spec = self.model.kinematics, self.model.config.dt, self.model.patch_spec
        B = u.shape[0]
        eye = torch.eye(2, dtype=u.dtype).expand(B, 2, 2)
        v, w, tv, tw = self._limit_dual(u[:, 0], u[:, 1], eye[:, :, 0], eye[:, :, 1])
        cp = torch.cos(pitch)
        s, ts = (v * cp, tv * cp.unsqueeze(1)) if kin.slope_projection else (v, tv)
        dpsi, tpsi = w * dt, tw * dt
        q = dpsi * (0.5 / math.pi)
        pq = math.pi * q
        safe = torch.where(q == 0, torch.ones_like(q), q)
        dsinc = torch.where(q == 0, torch.zeros_like(q), (pq * torch.cos(pq) - torch.sin(pq)) / (math.pi * safe * safe))
        sinc = torch.sinc(q)
        chord = s * dt * sinc
        tchord = ts * dt * sinc.unsqueeze(1) + (s * dt * dsinc).unsqueeze(1) * tpsi * (0.5 / math.pi)
        ch, sh = torch.cos(0.5 * dpsi), torch.sin(0.5 * dpsi)
        dx, dy = chord * ch, chord * sh
        c_ = chord.unsqueeze(1)
        tdx = tchord * ch.unsqueeze(1) - c_ * sh.unsqueeze(1) * 0.5 * tpsi
        tdy = tchord * sh.unsqueeze(1) + c_ * ch.unsqueeze(1) * 0.5 * tpsi
        cx, cy = kin.contact_points(dx, dy, dpsi)  # (B, 4): FL, FR, RL, RR
        L, W = kin.robot.wheelbase, kin.robot.track
        ox = torch.tensor([0.5 * L, 0.5 * L, -0.5 * L, -0.5 * L], dtype=u.dtype)
        oy = torch.tensor([0.5 * W, -0.5 * W, 0.5 * W, -0.5 * W], dtype=u.dtype)
        c, sn = torch.cos(dpsi)[:, None, None], torch.sin(dpsi)[:, None, None]
        tp = tpsi.unsqueeze(2)
        tcx = tdx.unsqueeze(2) + (-ox * sn - oy * c) * tp  # (B, 2, 4)
        tcy = tdy.unsqueeze(2) + (ox * c - oy * sn) * tp
        filled = _fill_unknown(patch, -kin.ride_height)
        zc = _patch_lookup(filled, spec, cx, cy)
        # the lookup's slopes: r = (s − s_0)/res clamped to [0, R − 1] (gradient kept at the bounds), fr = r − r0
        _, R, C = filled.shape
        res = spec.resolution
        r_raw, c_raw = (cx - float(spec.along()[0])) / res, (cy - float(spec.across()[0])) / res
        r, cc = r_raw.clamp(0.0, R - 1.0), c_raw.clamp(0.0, C - 1.0)
        r0 = torch.clamp(torch.floor(r), max=R - 2.0)
        c0 = torch.clamp(torch.floor(cc), max=C - 2.0)
        fr, fc = r - r0, cc - c0
        base = (torch.arange(B) * (R * C))[:, None] + r0.long() * C + c0.long()
        flat = filled.reshape(-1)
        h00, h10, h01, h11 = flat[base], flat[base + C], flat[base + 1], flat[base + C + 1]
        d = h11 - h10 - h01 + h00
        dz_dr = ((h10 - h00) + fc * d) * ((r_raw >= 0) & (r_raw <= R - 1.0)).to(u.dtype) / res
        dz_dc = ((h01 - h00) + fr * d) * ((c_raw >= 0) & (c_raw <= C - 1.0)).to(u.dtype) / res
        tzc = dz_dr.unsqueeze(1) * tcx + dz_dc.unsqueeze(1) * tcy  # (B, 2, 4)
        front, rear = 0.5 * (zc[:, 0] + zc[:, 1]), 0.5 * (zc[:, 2] + zc[:, 3])
        left, right = 0.5 * (zc[:, 0] + zc[:, 2]), 0.5 * (zc[:, 1] + zc[:, 3])
        tfront, trear = 0.5 * (tzc[..., 0] + tzc[..., 1]), 0.5 * (tzc[..., 2] + tzc[..., 3])
        tleft, tright = 0.5 * (tzc[..., 0] + tzc[..., 2]), 0.5 * (tzc[..., 1] + tzc[..., 3])
        g = -(front - rear) / L
        pitch_n = torch.atan(g)
        tpitch = (-(tfront - trear) / L) / (1.0 + g * g).unsqueeze(1)
        gy = (left - right) / W
        qq = gy * torch.cos(pitch_n)
        roll_n = torch.atan(qq)
        tq = (tleft - tright) / W * torch.cos(pitch_n).unsqueeze(1) - (gy * torch.sin(pitch_n)).unsqueeze(1) * tpitch
        troll = tq / (1.0 + qq * qq).unsqueeze(1)
        primal = torch.stack([dx, dy, dpsi, roll_n, pitch_n, zc.mean(dim=-1) + kin.ride_height], dim=-1)
        return primal, torch.stack([tdx, tdy, tpsi, troll, tpitch, tzc.mean(dim=-1)], dim=-1)

    def forward(
        self, patch: torch.Tensor, roll_pitch: torch.Tensor, u: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(delta (B, 6), delta_dot (B, 6, 2))``."""
        net, cfg = self.net, self.model.config
        dtype = roll_pitch.dtype
        base, tbase = self._baseline(patch, roll_pitch[:, 1], u)
        if not cfg.residual:
            base, tbase = torch.zeros_like(base), torch.zeros_like(tbase)
        # ForwardDynamicsNet.forward, with the tangent of its input z = [features, (roll, pitch, v, ω) /
        # input_scale, baseline / output_scale]: the features do not depend on u
        clip = net.config.height_clip
        mask = patch == patch
        heights = torch.nan_to_num(patch, nan=0.0).clamp(-clip, clip) / clip
        feats = net.features(net.cnn(torch.stack([heights, mask.to(dtype)], dim=1)).flatten(1))
        scale = net.output_scale.to(dtype)
        z = torch.cat([feats, torch.cat([roll_pitch, u], dim=-1) / net.input_scale.to(dtype), base / scale], dim=-1)
        eye = torch.eye(2, dtype=dtype).expand(u.shape[0], 2, 2)
        tin = torch.cat([torch.zeros_like(eye), eye], dim=-1) / net.input_scale.to(dtype)
        tz = torch.cat([torch.zeros(u.shape[0], 2, feats.shape[1], dtype=dtype), tin, tbase / scale], dim=-1)
        out, tout = dual(net.mlp, z, tz)
        delta, tdelta = out * scale, tout * scale
        if cfg.residual:
            delta, tdelta = base + delta, tbase + tdelta
        return delta, tdelta.transpose(1, 2)
