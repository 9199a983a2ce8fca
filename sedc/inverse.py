"""Inverse dynamics models ``u_t = f_φ(y_t, y_{t+1})`` (`SEDCConfig.inverse_model`).

* ``"ar-mlp"``, the seed paper's: an MLP autoregressive over control components (ReLU, 64
  hidden units in the paper) on the standardized pair ``(y_t, y_{t+1})`` (`pair_features`),
  `InverseDynamics` with ``closed_form=False``.
* ``"features"``, the toolkit's: the same autoregressive network on transition features (below),
  plus a closed-form least-squares part (`InverseDynamics.fit_linear`), trained on after the
  joint training for ``inverse_steps`` more steps.
* ``"field-conv"``: a translation-equivariant convolution over the grid of a 1-D field system
  (`FieldInverseDynamics`).

Transition features of ``"features"`` (all computed in physical units, then standardized with statistics of
the training transitions stored in the model):

* every component i: the difference quotient ``(y_{t+1}[i] − y_t[i]) / dt``;
* non-angular component i: ``y_t[i]``;
* angle-valued component i (``system.angular``): ``sin y_t[i], cos y_t[i], sin y_{t+1}[i],
  cos y_{t+1}[i]``;
* with 2 to `MAX_PAIRWISE` angle-valued components, for every pair i < j of them, ``sin`` and
  ``cos`` of ``y_t[j] − y_t[i]`` and of ``y_{t+1}[j] − y_{t+1}[i]``. Coupled phase systems
  (Kuramoto, the swing equation) interact through phase differences, so their couplings are
  linear in these features; with more angles the pairs are left out (their number grows as
  N²) and the network learns the coupling from the single-angle features alone.

Architecture: ``u = L x + w(h) + g(h, u_{<m})`` on the standardized features ``x`` (``L x``
only with ``closed_form=True``), where

* ``L x`` is a linear map fitted in closed form by ridge least squares on the training
  transitions (`InverseDynamics.fit_linear`) and then frozen. For a linear system this alone
  is the least-squares inverse (and for rank-deficient inputs the conditional-mean split of
  the data, u1 ≈ u2); it is what makes the model accurate with little data (the README
  quotes the control errors with and without it);
* ``h = MLP(x)`` is a trunk of ``activation`` (`SEDCConfig.inverse_activation`: ReLU, or SiLU
  ``x σ(x)``, whose units cannot die) and ``w`` a linear head, initialised at zero, which learn
  the residual of ``L x``;
* ``g`` is a masked (MADE-style) layer pair of the same activation, its output layer initialised at zero, whose
  output m only sees ``u_j`` with ``j < m``. Training uses the true earlier components
  (teacher forcing); inference fills the components in order ``m = 0..M−1``, so u2 can
  complete whatever u1 left.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .unet import Mish

#: Candidate ridge weights ρ of `InverseDynamics.fit_linear` (relative to the number of rows).
RIDGES = (1e-8, 1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)
#: Relative singular-value cutoff of `InverseDynamics.fit_linear` (features are float32: about
#: 1e-7 relative precision, so directions below 1e-4 of the largest are rounding noise).
RCOND = 1e-4
#: Largest number of angle-valued components for which pairwise-difference features are used.
MAX_PAIRWISE = 16


def _pairs(n_angular: int) -> int:
    return n_angular * (n_angular - 1) // 2 if 2 <= n_angular <= MAX_PAIRWISE else 0


def feature_dim(state_dim: int, angular: tuple[int, ...]) -> int:
    """``F`` of `transition_features`: ``2N + 3|A| + 4 P`` with ``P`` the angle pairs
    (``|A|(|A|−1)/2`` for ``2 ≤ |A| ≤ MAX_PAIRWISE``, else 0)."""
    a = len(tuple(angular))
    return 2 * state_dim + 3 * a + 4 * _pairs(a)


def pair_features(y_t: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
    """The paper's inverse-model input, the pair ``[y_t, y_{t+1}]``: ``(…, N), (…, N) -> (…, 2N)``."""
    return torch.cat([y_t, y_next], dim=-1)


def transition_features(y_t: torch.Tensor, y_next: torch.Tensor, angular: tuple[int, ...], dt: float) -> torch.Tensor:
    """Raw features of transitions ``(…, N), (…, N) -> (…, F)`` (see the module docstring),
    ``F = feature_dim(N, angular)``."""
    diff = (y_next - y_t) / dt
    ang = list(angular)
    plain = [i for i in range(y_t.shape[-1]) if i not in set(ang)]
    parts = [diff, y_t[..., plain]]
    if ang:
        a, b = y_t[..., ang], y_next[..., ang]
        parts += [a.sin(), a.cos(), b.sin(), b.cos()]
        if _pairs(len(ang)):
            i, j = torch.triu_indices(len(ang), len(ang), 1, device=y_t.device)
            for z in (a, b):
                d = z[..., j] - z[..., i]
                parts += [d.sin(), d.cos()]
    return torch.cat(parts, dim=-1)


class MaskedLinear(nn.Linear):
    """``y = x (W ⊙ mask)ᵀ + b``, a linear layer with a fixed connectivity mask."""

    def __init__(self, c_in: int, c_out: int, mask: torch.Tensor) -> None:
        super().__init__(c_in, c_out)
        self.register_buffer("mask", mask.float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x (W ⊙ mask)ᵀ + b``: (…, c_out) from ``x`` (…, c_in)."""
        return F.linear(x, self.weight * self.mask, self.bias)


#: Activations of `InverseDynamics` (`SEDCConfig.inverse_activation`).
ACTIVATIONS = {"relu": F.relu, "silu": F.silu}


class InverseDynamics(nn.Module):
    """``f_φ``: standardized features ``(…, F)`` and controls ``(…, M)`` -> standardized controls.

    Parameters
    ----------
    feature_dim : int
        ``F`` of `transition_features`.
    control_dim : int
        ``M``.
    hidden, layers : int
        Width and depth of the trunk.
    closed_form : bool
        With the linear part ``L x`` fitted by `fit_linear` (the toolkit's ``"features"``
        model); False is the plain autoregressive MLP (the paper's ``"ar-mlp"``).
    activation : str
        ``"relu"`` (``max(0, x)``, the paper's) or ``"silu"`` (``x σ(x)``) in the trunk and
        the autoregressive layer pair. A ReLU unit whose input is negative on every training
        transition has no gradient and stays dead; SiLU has a gradient everywhere.
    """

    def __init__(self, feature_dim: int, control_dim: int, hidden: int = 256, layers: int = 3,
                 closed_form: bool = True, activation: str = "relu") -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}; got {activation!r}")
        self.M = control_dim
        self.act = ACTIVATIONS[activation]
        self.linear: nn.Linear | None = None
        if closed_form:
            self.linear = nn.Linear(feature_dim, control_dim)
            self.linear.requires_grad_(False)  # fitted in closed form by `fit_linear`
            nn.init.zeros_(self.linear.weight)
            nn.init.zeros_(self.linear.bias)
        mods: list[nn.Module] = []
        c = feature_dim
        for _ in range(layers):
            mods += [nn.Linear(c, hidden), nn.ReLU() if activation == "relu" else nn.SiLU()]
            c = hidden
        self.trunk = nn.Sequential(*mods)
        self.head = nn.Linear(hidden, control_dim)
        nn.init.zeros_(self.head.weight)  # the network starts at the least-squares map
        nn.init.zeros_(self.head.bias)
        if control_dim > 1:
            # degrees: trunk features 0, u_j has degree j + 1, hidden units 1..M-1, output m sees degree <= m
            ar_hidden = max(hidden // 2, control_dim)
            deg_in = torch.cat([torch.zeros(hidden), torch.arange(1, control_dim + 1).float()])
            deg_h = 1 + torch.arange(ar_hidden) % (control_dim - 1)
            deg_out = torch.arange(control_dim).float()
            self.ar1 = MaskedLinear(hidden + control_dim, ar_hidden, (deg_in[None, :] <= deg_h[:, None]))
            self.ar2 = MaskedLinear(ar_hidden, control_dim, (deg_h[None, :] <= deg_out[:, None]))
            nn.init.zeros_(self.ar2.weight)
            nn.init.zeros_(self.ar2.bias)
        else:
            self.ar1 = self.ar2 = None

    @torch.no_grad()
    def fit_linear(self, feats: torch.Tensor, u: torch.Tensor, ridge: float | None = None,
                   holdout: float = 0.2, rcond: float = RCOND) -> float | None:
        """Set ``L x + b`` to the truncated ridge least-squares fit of ``u (n, M)`` on ``feats
        (n, F)``, in float64 on centred data (the bias is not penalised)::

            XᵀX = V diag(s²) Vᵀ,   W = V_r diag(1 / (s_r² + ρ n)) V_rᵀ Xᵀ U,   b = ū − x̄ W

        where ``r`` keeps the directions with ``s ≥ rcond · s_max``. The truncation drops
        feature directions the data never excite: for a linear system the difference quotient
        is an exact linear function of the state and of ``B u``, so some feature directions
        carry only float32 rounding noise; weights fitted to that noise would turn generated
        (slightly inconsistent) states into huge controls. ``ridge=None`` chooses ρ from
        ``RIDGES`` by the mean squared error on the last ``holdout`` share of the rows (callers
        pass transitions trajectory by trajectory, so this holds out whole trajectories), then
        refits on every row. Returns the fit's RMS residual (standardized units) on all rows;
        None (nothing fitted) for a model built with ``closed_form=False``."""
        if self.linear is None:
            return None
        X, Y = feats.double(), u.double()

        def solver(A: torch.Tensor, B: torch.Tensor):
            xm, ym = A.mean(0), B.mean(0)
            Ac, Bc = A - xm, B - ym
            lam, V = torch.linalg.eigh(Ac.T @ Ac)
            keep = lam >= (rcond ** 2) * lam.max().clamp(min=1e-300)
            V, lam = V[:, keep], lam[keep]
            proj = V.T @ (Ac.T @ Bc)

            def solve(rho: float) -> tuple[torch.Tensor, torch.Tensor]:
                W = V @ (proj / (lam + rho * A.shape[0])[:, None])
                return W, ym - xm @ W

            return solve

        if ridge is None:
            n_fit = int(round((1 - holdout) * X.shape[0]))
            if 0 < n_fit < X.shape[0]:
                solve = solver(X[:n_fit], Y[:n_fit])
                errs = []
                for r in RIDGES:
                    W, b = solve(r)
                    errs.append(float(((X[n_fit:] @ W + b - Y[n_fit:]) ** 2).mean()))
                ridge = RIDGES[min(range(len(RIDGES)), key=errs.__getitem__)]
            else:
                ridge = RIDGES[len(RIDGES) // 2]
        W, b = solver(X, Y)(float(ridge))
        self.ridge = float(ridge)
        self.linear.weight.copy_(W.T.to(self.linear.weight.dtype))
        self.linear.bias.copy_(b.to(self.linear.bias.dtype))
        return float(((X @ W + b - Y) ** 2).mean().sqrt())

    def _base(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        out = self.head(h)
        return out if self.linear is None else out + self.linear(x)

    def _out(self, x: torch.Tensor, h: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        out = self._base(x, h)
        if self.ar1 is not None:
            out = out + self.ar2(self.act(self.ar1(torch.cat([h, u], dim=-1))))
        return out

    def teacher_forced(self, feats: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """All components at once given the true controls ``u`` (training): ``(…, M)``."""
        return self._out(feats, self.trunk(feats), u)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """Controls filled component by component: ``(…, F) -> (…, M)``.

        The first AR layer's pre-activation is ``W_h h + b + Σ_{j<m} W_u[:, j] u_j`` when
        component m is filled (the mask zeroes what m may not see), so it is built up by one
        rank-one update per component: O(M · hidden) work per row instead of O(M² · hidden)."""
        h = self.trunk(feats)
        base = self._base(feats, h)
        if self.ar1 is None:
            return base
        W = self.ar1.weight * self.ar1.mask
        nh = h.shape[-1]
        pre = F.linear(h, W[:, :nh], self.ar1.bias)
        W_u = W[:, nh:]
        W2 = self.ar2.weight * self.ar2.mask
        cols = []
        for m in range(self.M):
            u_m = base[..., m] + self.act(pre) @ W2[m] + self.ar2.bias[m]
            cols.append(u_m)
            if m + 1 < self.M:
                pre = pre + u_m[..., None] * W_u[:, m]
        return torch.stack(cols, dim=-1)


#: Dilations of the residual blocks of `FieldInverseDynamics` (receptive field ±2 ± Σ d = ±64
#: grid points: burgers' state moves up to about 25 points in one 0.1 s interval).
FIELD_DILATIONS = (1, 2, 4, 8, 16, 1, 2, 4, 8, 16)


#: The convolutional inverse models (batches of ``inverse_field_batch`` transitions).
CONV_KINDS = ("field-conv", "frame-conv")


def resolve_inverse_model(name: str, system: object) -> str:
    """``"ar-mlp"``, ``"features"``, ``"field-conv"`` or ``"frame-conv"`` for the config's
    ``inverse_model``: ``"auto"`` is ``"frame-conv"`` for a system whose observation is an image
    frame (``system.frames``, the jellyfish), ``"field-conv"`` for a 1-D field system
    (``system.field`` with as many controls as grid points), else ``"features"``; a
    convolutional kind for a system without its structure raises ValueError."""
    is_field = bool(getattr(system, "field", False)) and getattr(system, "control_dim", None) == getattr(system, "state_dim", None)
    has_frames = getattr(system, "frames", None) is not None
    if name == "auto":
        return "frame-conv" if has_frames else "field-conv" if is_field else "features"
    if name == "field-conv" and not is_field:
        raise ValueError(f"inverse_model='field-conv' needs a 1-D field system (system.field and control_dim == state_dim); "
                         f"{getattr(system, 'name', system)!r} is not one: use 'features', 'ar-mlp' or 'auto'")
    if name == "frame-conv" and not has_frames:
        raise ValueError(f"inverse_model='frame-conv' needs a system whose observation is an image frame (system.frames); "
                         f"{getattr(system, 'name', system)!r} has none: use 'features', 'ar-mlp' or 'auto'")
    return name


def field_features(y_t: torch.Tensor, y_next: torch.Tensor, dt: float) -> torch.Tensor:
    """Raw channels of a field transition ``(…, N), (…, N) -> (…, 3, N)``: ``y_t``,
    ``y_{t+1}`` and the difference quotient ``(y_{t+1} − y_t) / dt`` at every grid point."""
    return torch.stack([y_t, y_next, (y_next - y_t) / dt], dim=-2)


class FieldInverseDynamics(nn.Module):
    """Inverse model of a 1-D field system (``system.field``): ``u_t(x_i) = g_φ(y_t, y_{t+1})(x_i)``.

    A residual, dilated convolutional network over the grid, the same weights at every point
    (translation-equivariant), zero padding (the Dirichlet boundary's ghost values)::

        h = Conv_5(x),   h ← h + Conv_1(Mish(Conv_3,d(Mish(h))))  for d in FIELD_DILATIONS,
        u = Conv_1(h)

    Input ``x (…, 3, N)``: `field_features` scaled per channel by one scalar each (no shift,
    so a zero state stays zero at the padded boundary); output ``(…, N)`` in the model's
    standardized control units. Why not the autoregressive MLP of `InverseDynamics` there: a
    field's control at x_i is fixed by the transition near x_i, and every grid point of every
    transition is a training example for one shared stencil, where the MLP must learn a
    2N → N map from whole transitions (the README quotes both models' held-out errors with
    `python bench/sedc.py burgers` and `--set inverse_model="features"`). The autoregressive
    order over grid points adds nothing when, as for burgers, every point has its own
    control; the model is not autoregressive.

    Parameters
    ----------
    width : int
        Channels of the hidden convolutions.
    dilations : tuple of int
        Dilation of each residual block's kernel-3 convolution.
    """

    def __init__(self, width: int = 32, dilations: tuple[int, ...] = FIELD_DILATIONS) -> None:
        super().__init__()
        self.inp = nn.Conv1d(3, width, 5, padding=2)
        self.blocks = nn.ModuleList(
            nn.Sequential(Mish(), nn.Conv1d(width, width, 3, padding=d, dilation=d), Mish(), nn.Conv1d(width, width, 1))
            for d in dilations
        )
        self.out = nn.Conv1d(width, 1, 1)

    def fit_linear(self, feats: torch.Tensor, u: torch.Tensor, **_: object) -> None:
        """No closed-form part (the convolution is trained by gradient steps only); returns None."""
        return None

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """``(…, 3, N) -> (…, N)``."""
        lead = feats.shape[:-2]
        h = self.inp(feats.reshape(-1, *feats.shape[-2:]))
        for block in self.blocks:
            h = h + block(h)
        return self.out(h)[:, 0].reshape(*lead, feats.shape[-1])

    def teacher_forced(self, feats: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Training call; the same as `forward` (not autoregressive, ``u`` is unused)."""
        return self.forward(feats)


class FrameInverseDynamics(nn.Module):
    """Inverse model of a system whose observation is an image frame plus a few extra
    components (``system.frames = (C, H, W)``; the jellyfish's pooled (u, v, p) and θ):
    ``u_t = g_φ(y_t, y_{t+1})``.

    The two frames, stacked as 2C channels, pass a small 2-D convolutional network (zero
    padding, Mish)::

        h ← Mish(Conv_3,stride 2(h)) three times (2C → w → 2w → 4w channels, H × W → H/8 × W/8),
        u = MLP([flatten(h), e_t, e_{t+1}])  (one hidden layer of ``hidden``)

    The first convolution has stride 2 as well: at full resolution its activations over every
    transition of a guided plan batch made most of the guidance cost.

    with ``e`` the extra components (θ). Input: the pair features ``(y_t, y_{t+1})``
    (…, 2N), standardized per component like every inverse model's; output (…, M) in the
    model's standardized control units. The image's 2-D structure gives one small stencil
    shared over the frame, where an MLP on 2N = 6 146 inputs would need 1.6 M weights in its
    first layer alone.

    Parameters
    ----------
    frames : (C, H, W)
        The frame at the start of every observation (channel-major), H and W multiples of 8.
    observation_dim : int
        N: the frame's C·H·W components, then the extras.
    controls : int
        M.
    width, hidden : int
        Channels of the first convolution; width of the MLP head.
    """

    def __init__(self, frames: tuple[int, int, int], observation_dim: int, controls: int, width: int = 16,
                 hidden: int = 256) -> None:
        super().__init__()
        C, H, W = (int(v) for v in frames)
        if H % 8 or W % 8 or C * H * W > observation_dim:
            raise ValueError(f"frames (C, H, W) = {tuple(frames)} must have H and W multiples of 8 and fit in the "
                             f"observation of {observation_dim} components")
        self.frames, self.N, self.extra = (C, H, W), int(observation_dim), int(observation_dim) - C * H * W
        w = int(width)
        self.conv = nn.Sequential(
            nn.Conv2d(2 * C, w, 3, stride=2, padding=1), Mish(),
            nn.Conv2d(w, 2 * w, 3, stride=2, padding=1), Mish(),
            nn.Conv2d(2 * w, 4 * w, 3, stride=2, padding=1), Mish(),
        )
        self.head = nn.Sequential(nn.Linear(4 * w * (H // 8) * (W // 8) + 2 * self.extra, hidden), Mish(),
                                  nn.Linear(hidden, controls))

    def fit_linear(self, feats: torch.Tensor, u: torch.Tensor, **_: object) -> None:
        """No closed-form part (trained by gradient steps only); returns None."""
        return None

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """``(…, 2N) -> (…, M)``."""
        lead = feats.shape[:-1]
        x = feats.reshape(-1, 2, self.N)
        C, H, W = self.frames
        img = x[:, :, : C * H * W].reshape(-1, 2 * C, H, W)
        h = self.conv(img).flatten(1)
        out = self.head(torch.cat([h, x[:, :, C * H * W:].reshape(x.shape[0], -1)], dim=1))
        return out.reshape(*lead, -1)

    def teacher_forced(self, feats: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Training call; the same as `forward` (not autoregressive, ``u`` is unused)."""
        return self.forward(feats)
