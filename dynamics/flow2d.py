"""A batched, differentiable 2-D incompressible Navier–Stokes solver on a periodic box (torch).

The building block of the jellyfish card: velocity ``(u, v)`` on an ``ny × nx`` cell-centred
grid of the box ``[0, Lx) × [0, Ly)``, periodic in both directions, advanced by operator
splitting over one time step ``h``:

1. **advection**, semi-Lagrangian: every grid value is taken from its departure point
   ``x − h·u(x)`` by periodic bilinear interpolation, with MacCormack's error compensation
   (`PeriodicGrid.advect`; stable at any step, second order at smooth fields);
2. **forcing** by Brinkman penalisation of a body with mask ``χ ∈ [0, 1]`` moving at
   ``u_b``: the implicit step of ``∂u/∂t = −χ (u − u_b) / η``,
   ``u ← (u + (h/η) χ u_b) / (1 + (h/η) χ)``;
3. **diffusion**, exact per Fourier mode: ``û ← exp(−ν h |k|²) û``, and
4. **projection** onto divergence-free fields by the Leray projector in Fourier space, in one
   spectral pass with the diffusion (the two commute),
   ``û ← û − k (k·û) / |k|²`` (the mean flow, ``k = 0``, is kept; on an even grid the Nyquist
   wavenumber of the first derivatives is 0, as a real field's Nyquist mode has none); the pressure that does it is
   ``p̂ = −i (k·û*) / (h |k|²)``, ``û*`` the field before the projection (``∇p = −(u − u*) / h``).

Everything is a torch operation on (B, ny, nx) tensors, so one call advances a batch of flows
and gradients pass through the whole step (to the body velocity, the mask and the initial
field). float64 by default, as the rest of the toolkit. The splitting is first order in the
step ``h`` (tests/test_flow2d.py: the Taylor–Green vortex's error halves with ``h``).
"""

from __future__ import annotations

import math

import torch


class PeriodicGrid:
    """Cell-centred grid of a periodic box and its Fourier wavenumbers.

    Parameters
    ----------
    nx, ny : int
        Cells in x and y (each at least 4).
    lx, ly : float
        Box lengths; cell sizes ``dx = lx / nx``, ``dy = ly / ny``; cell centres at
        ``(i + 1/2) dx``, ``(j + 1/2) dy``.
    dtype, device : torch dtype and device of every tensor made here.
    """

    def __init__(self, nx: int, ny: int, lx: float = 1.0, ly: float = 1.0, dtype: torch.dtype = torch.float64,
                 device: str | torch.device = "cpu") -> None:
        for name, n in (("nx", nx), ("ny", ny)):
            if isinstance(n, bool) or not isinstance(n, int) or n < 4:
                raise ValueError(f"{name} must be an int >= 4; got {n!r}")
        for name, length in (("lx", lx), ("ly", ly)):
            if not (isinstance(length, (int, float)) and math.isfinite(length) and length > 0):
                raise ValueError(f"{name} must be a positive finite number; got {length!r}")
        self.nx, self.ny, self.lx, self.ly = nx, ny, float(lx), float(ly)
        self.dx, self.dy = self.lx / nx, self.ly / ny
        self.dtype, self.device = dtype, torch.device(device)
        x = (torch.arange(nx, dtype=dtype, device=self.device) + 0.5) * self.dx
        y = (torch.arange(ny, dtype=dtype, device=self.device) + 0.5) * self.dy
        self.y, self.x = torch.meshgrid(y, x, indexing="ij")  # (ny, nx) each
        self._iy, self._ix = torch.meshgrid(torch.arange(ny, dtype=dtype, device=self.device),
                                            torch.arange(nx, dtype=dtype, device=self.device), indexing="ij")
        # half-spectrum wavenumbers of rfft2 (last axis x: 0 .. nx/2), shape (ny, nx // 2 + 1)
        kx = 2 * math.pi * torch.fft.rfftfreq(nx, d=self.dx, dtype=dtype, device=self.device)
        ky = 2 * math.pi * torch.fft.fftfreq(ny, d=self.dy, dtype=dtype, device=self.device)
        self.ky, self.kx = torch.meshgrid(ky, kx, indexing="ij")
        self.k2 = self.kx**2 + self.ky**2  # the Laplacian's symbol (diffusion)
        # first derivatives: the Nyquist wavenumber of an even grid is set to 0, as a real field's
        # Nyquist mode has no real derivative; divergence, vorticity and projection share it
        self.dkx = torch.where(torch.abs(self.kx) >= math.pi / self.dx - 1e-9, torch.zeros_like(self.kx), self.kx) if nx % 2 == 0 else self.kx
        self.dky = torch.where(torch.abs(self.ky) >= math.pi / self.dy - 1e-9, torch.zeros_like(self.ky), self.ky) if ny % 2 == 0 else self.ky
        self._dk2 = self.dkx**2 + self.dky**2
        self._dk2_safe = torch.where(self._dk2 > 0, self._dk2, torch.ones_like(self._dk2))

    def _fft(self, f: torch.Tensor) -> torch.Tensor:
        return torch.fft.rfft2(f)

    def _ifft(self, fh: torch.Tensor) -> torch.Tensor:
        return torch.fft.irfft2(fh, s=(self.ny, self.nx))

    def divergence(self, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Spectral divergence ``∂u/∂x + ∂v/∂y`` of (B, ny, nx) fields, (B, ny, nx)."""
        return self._ifft(1j * (self.dkx * self._fft(u) + self.dky * self._fft(v)))

    def vorticity(self, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Spectral vorticity ``∂v/∂x − ∂u/∂y``, (B, ny, nx)."""
        return self._ifft(1j * (self.dkx * self._fft(v) - self.dky * self._fft(u)))

    def project(self, u: torch.Tensor, v: torch.Tensor, h: float | None = None, nu: float = 0.0
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Leray projection of ``(u, v)`` (B, ny, nx): the divergence-free part, with the mean
        flow kept; with ``h`` also the pressure ``p`` (zero mean) with ``∇p = −(u_new − u)/h``.
        With ``nu > 0`` (and ``h``) the exact diffusion over ``h`` (`diffuse`) is applied in the
        same spectral pass; diffusion and projection commute (both are Fourier multipliers), so
        this equals ``project(diffuse(u), diffuse(v))`` and the pressure is that of the
        diffused field."""
        uh, vh = self._fft(u), self._fft(v)
        if nu:
            if h is None:
                raise ValueError("project(nu=...) needs the step h of the diffusion")
            decay = torch.exp(-nu * h * self.k2)
            uh, vh = uh * decay, vh * decay
        kdotu = self.dkx * uh + self.dky * vh
        phi = torch.where(self._dk2 > 0, kdotu / self._dk2_safe, torch.zeros_like(kdotu))
        un = self._ifft(uh - self.dkx * phi)
        vn = self._ifft(vh - self.dky * phi)
        p = None if h is None else self._ifft(-1j * phi / h)
        return un, vn, p

    def diffuse(self, f: torch.Tensor, nu: float, h: float) -> torch.Tensor:
        """``∂f/∂t = ν ∇²f`` over ``h``, exactly per Fourier mode: ``f̂ ← exp(−ν h |k|²) f̂``."""
        return self._ifft(self._fft(f) * torch.exp(-nu * h * self.k2))

    def _offsets(self, du: torch.Tensor, dv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
        """Fractional cell indices ``(gx, gy)`` of the points ``x + (du, dv)`` (box units,
        (B, ny, nx) displacements of the cell centres) and the padding ``P`` (cells) that holds
        them: ``gx ∈ [−P + 1, nx + P − 1)`` without wrapping."""
        gx = self._ix + du / self.dx
        gy = self._iy + dv / self.dy
        reach = max(float(du.detach().abs().max()) / self.dx, float(dv.detach().abs().max()) / self.dy) if du.numel() else 0.0
        if not math.isfinite(reach):
            raise ValueError("advection needs a finite velocity field; got NaN or inf values")
        return gx, gy, int(math.ceil(reach)) + 1

    def sample(self, f: torch.Tensor, xq: torch.Tensor, yq: torch.Tensor) -> torch.Tensor:
        """Periodic bilinear interpolation of ``f`` (B, ny, nx), or of C fields at once
        (B, C, ny, nx), at points ``(xq, yq)`` (B, ny, nx) in box coordinates; differentiable in
        ``f`` and in the points."""
        return self._shifted(f, xq - self.x, yq - self.y)

    def _shifted(self, f: torch.Tensor, du: torch.Tensor, dv: torch.Tensor) -> torch.Tensor:
        """`sample` at the cell centres displaced by ``(du, dv)``: the fields are padded
        periodically by as many cells as the largest displacement reaches and read by
        `torch.nn.functional.grid_sample` (bilinear, corners aligned to the cell centres)."""
        single = f.dim() == 3
        fields = f[:, None] if single else f
        gx, gy, P = self._offsets(du, dv)
        ny, nx = self.ny, self.nx
        if P > min(nx, ny):  # farther than one period: wrap the indices first (rare, slower)
            gx, gy, P = torch.remainder(gx, float(nx)), torch.remainder(gy, float(ny)), 1
        padded = torch.nn.functional.pad(fields, (P, P, P, P), mode="circular")  # (B, C, ny+2P, nx+2P)
        grid = torch.stack((2 * (gx + P) / (nx + 2 * P - 1) - 1, 2 * (gy + P) / (ny + 2 * P - 1) - 1), dim=-1)
        out = torch.nn.functional.grid_sample(padded, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return out[:, 0] if single else out

    def advect(self, fields: tuple[torch.Tensor, ...], u: torch.Tensor, v: torch.Tensor, h: float,
               scheme: str = "maccormack") -> tuple[torch.Tensor, ...]:
        """Semi-Lagrangian advection of ``fields`` (each (B, ny, nx)) by the velocity ``(u, v)``
        over ``h``.

        ``scheme="linear"``: each value is taken from the departure point ``x − h u(x)``
        (operator ``A``); its interpolation acts as a numerical viscosity of about
        ``|u| dx / 2``, first order in the grid spacing. ``"maccormack"`` (default; Selle et al.
        2008): ``f̃ = A f``, then ``f ← f̃ + (f − Ā f̃) / 2`` with ``Ā`` the backward step,
        which cancels the leading interpolation error (second order), limited to the range of
        the four values ``A`` interpolated from, so that it creates no new extrema."""
        if scheme not in ("linear", "maccormack"):
            raise ValueError(f"scheme must be 'linear' or 'maccormack'; got {scheme!r}")
        f = torch.stack(fields, dim=1)  # (B, C, ny, nx): every field shares the departure points
        du, dv = -h * u, -h * v
        fwd = self._shifted(f, du, dv)
        if scheme == "linear":
            return tuple(fwd.unbind(1))
        back = self._shifted(fwd, -du, -dv)
        corrected = fwd + 0.5 * (f - back)
        lo, hi = self._neighbour_range(f, du, dv)
        return tuple(torch.clamp(corrected, lo, hi).unbind(1))

    def _neighbour_range(self, f: torch.Tensor, du: torch.Tensor, dv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Min and max of the four grid values around each cell centre displaced by
        ``(du, dv)``, for fields (B, C, ny, nx): the periodic 2 × 2 block minima and maxima,
        read at the points' lower left cells."""
        B, C = f.shape[:2]
        gx, gy, P = self._offsets(du, dv)
        if P > min(self.nx, self.ny):
            gx, gy, P = torch.remainder(gx, float(self.nx)), torch.remainder(gy, float(self.ny)), 1
        padded = torch.nn.functional.pad(f, (P, P + 1, P, P + 1), mode="circular")
        a, b = padded[..., :-1, :-1], padded[..., :-1, 1:]
        c, d = padded[..., 1:, :-1], padded[..., 1:, 1:]
        lo = torch.minimum(torch.minimum(a, b), torch.minimum(c, d)).reshape(B, C, -1)
        hi = torch.maximum(torch.maximum(a, b), torch.maximum(c, d)).reshape(B, C, -1)
        width = self.nx + 2 * P  # lo and hi hold the padded grid: no index wraps
        idx = ((torch.floor(gy).long() + P) * width + torch.floor(gx).long() + P).reshape(B, 1, -1).expand(B, C, -1)
        shape = (B, C, self.ny, self.nx)
        return torch.gather(lo, 2, idx).reshape(shape), torch.gather(hi, 2, idx).reshape(shape)


def penalize(u: torch.Tensor, v: torch.Tensor, chi: torch.Tensor, ub: torch.Tensor, vb: torch.Tensor, h: float,
             eta: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Implicit Brinkman step: ``u ← (u + (h/η) χ u_b) / (1 + (h/η) χ)`` for each component;
    ``χ`` (B, ny, nx) the body mask in [0, 1], ``(u_b, v_b)`` the body's velocity field."""
    if not eta > 0:
        raise ValueError(f"eta must be positive; got {eta!r}")
    a = (h / eta) * chi
    return (u + a * ub) / (1 + a), (v + a * vb) / (1 + a)


def step(grid: PeriodicGrid, u: torch.Tensor, v: torch.Tensor, nu: float, h: float,
         chi: torch.Tensor | None = None, ub: torch.Tensor | None = None, vb: torch.Tensor | None = None,
         eta: float = 1e-4) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One split step (module docstring) of ``(u, v)`` (B, ny, nx); returns ``(u, v, p)`` after
    it, ``p`` the projection's pressure. ``chi``, ``ub``, ``vb``: the body (None: no body)."""
    u, v = grid.advect((u, v), u, v, h)
    if chi is not None:
        zero = torch.zeros_like(u)
        u, v = penalize(u, v, chi, zero if ub is None else ub, zero if vb is None else vb, h, eta)
    return grid.project(u, v, h, nu=nu)


class TwoWingBody:
    """The jellyfish's body: two mirror-image ellipse wings hinged at one point.

    Wing ``s ∈ {+1, −1}`` (upper, lower) is an ellipse of length ``length`` and thickness
    ``thickness`` whose major axis runs from the hinge ``(xh, yh)`` at angle ``s·θ`` from the
    +x direction (downstream): centre ``H + (L/2)(cos sθ, sin sθ)``. ``θ`` is the half opening
    angle. The mask is smooth, ``χ = (1 − tanh(d / ε)) / 2`` with ``d = b (ρ − 1)`` an
    approximate signed distance (``ρ = sqrt((ξ/a)² + (ζ/b)²)`` in the wing's frame, ``a = L/2``,
    ``b = thickness/2``) and ``ε`` the smoothing width (one cell by default); two overlapping
    wings take the larger mask. The body rotates rigidly about the hinge: wing ``s`` moves at
    ``u_b = s θ̇ (−(y − yh), x − xh)``.

    Parameters
    ----------
    grid : PeriodicGrid
    hinge : (xh, yh) in box units.
    length, thickness : float, box units.
    eps : float, optional
        Smoothing width (default ``max(dx, dy)``).
    """

    def __init__(self, grid: PeriodicGrid, hinge: tuple[float, float], length: float, thickness: float,
                 eps: float | None = None) -> None:
        if not (length > 0 and thickness > 0 and thickness < length):
            raise ValueError(f"need 0 < thickness < length; got length={length!r}, thickness={thickness!r}")
        self.grid, self.hinge = grid, (float(hinge[0]), float(hinge[1]))
        self.length, self.thickness = float(length), float(thickness)
        self.eps = float(max(grid.dx, grid.dy) if eps is None else eps)

    def fields(self, theta: torch.Tensor, theta_dot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(χ, u_b, v_b)``, each (B, ny, nx), at opening angles ``theta`` (B,) rad moving at
        ``theta_dot`` (B,) rad per time unit; differentiable in both."""
        g = self.grid
        xh, yh = self.hinge
        a, b = self.length / 2, self.thickness / 2
        th = theta.reshape(-1, 1, 1)
        om = theta_dot.reshape(-1, 1, 1)
        rx, ry = g.x - xh, g.y - yh
        c, sn = torch.cos(th), torch.sin(th)
        along, across = rx * c, ry * sn  # wing s: ξ = rx cos θ + s ry sin θ − a, ζ = −s rx sin θ + ry cos θ
        cross_x, cross_y = rx * sn, ry * c
        rho2 = [((along + s * across - a) / a) ** 2 + ((cross_y - s * cross_x) / b) ** 2 for s in (1.0, -1.0)]
        upper = rho2[0] <= rho2[1]  # the nearer wing (the larger mask: χ falls with ρ)
        rho = torch.sqrt(torch.minimum(rho2[0], rho2[1]) + 1e-30)
        chi = 0.5 * (1 - torch.tanh(b * (rho - 1) / self.eps))
        sign = torch.where(upper, 1.0, -1.0).to(rx.dtype)
        return chi, -sign * om * ry, sign * om * rx


def sponge(grid: PeriodicGrid, width: float, x0: float | None = None) -> torch.Tensor:
    """A damping mask (ny, nx) in [0, 1]: 1 on the strip of ``width`` centred at ``x0`` (default
    the box's periodic seam, x = 0 ≡ Lx), falling off as cos² over another ``width`` on either
    side; penalising the velocity towards rest there stops the wake from re-entering the box
    through its periodic seam."""
    if not 0 < width < grid.lx / 4:
        raise ValueError(f"sponge width must lie in (0, Lx/4) = (0, {grid.lx / 4:g}); got {width!r}")
    x0 = 0.0 if x0 is None else float(x0)
    d = torch.remainder(grid.x - x0 + grid.lx / 2, grid.lx) - grid.lx / 2  # periodic distance to x0
    ramp = torch.clamp((d.abs() - width / 2) / width, 0.0, 1.0)
    return torch.cos(0.5 * math.pi * ramp) ** 2


def body_force(grid: PeriodicGrid, u: torch.Tensor, v: torch.Tensor, chi: torch.Tensor, ub: torch.Tensor,
               vb: torch.Tensor, h: float, eta: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The force (B,), (B,) per unit depth that the fluid exerts on the body during one Brinkman
    step from ``(u, v)`` (the field before `penalize`): ``F = ∫ (u − u_new) / h dA``, the
    momentum the penalisation removes from the fluid in unit time (box units)."""
    pu, pv = penalize(u, v, chi, ub, vb, h, eta)
    dA = grid.dx * grid.dy
    return ((u - pu) / h).sum(dim=(1, 2)) * dA, ((v - pv) / h).sum(dim=(1, 2)) * dA
