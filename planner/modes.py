"""Mode-function sets for the modal form of the backbone shape functions (2.5).

The shape functions are restricted to

.. math::

    θ(s) = \\sum_{i=1}^{N_θ} a_i Φ_i(σ), \\qquad l(s) = 1 + \\sum_{j=1}^{N_l} b_j Ψ_j(σ),

with σ = s / L the normalised arc length. The paper writes l(s) = Σ a_i Φ_i over the
extensible modes; we write the stretch as 1 + ε(s) (2.2) so that b = 0 is the
inextensible reference and a participation vector of zeros is the straight backbone
when every θ mode vanishes at σ = 0 (the paper's own set (3.3.9) does not).

The participation vector is ``a = [a_1 … a_Nθ, b_1 … b_Nl]`` of shape (N,), θ modes first.
A *shape* is the pair (mode set, participation factors): :class:`ModalShape`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from planner._checks import count, finite_array

ModeFunction = Callable[[np.ndarray], np.ndarray]
"""A vectorised mode function: σ of shape (k,) in [0, 1] → values of shape (k,)."""

TWO_PI = 2.0 * np.pi


def _sigma(sigma) -> np.ndarray:
    """Normalised arc lengths as a finite 1-D float array, shape (k,)."""
    sigma = np.atleast_1d(finite_array("sigma", sigma))
    if sigma.ndim != 1:
        raise ValueError(f"Expected `sigma` to have shape (k,), got {sigma.shape}")
    return sigma


@dataclass(frozen=True)
class Mode:
    """One mode function Φ(σ) with a human-readable name."""

    name: str
    fn: ModeFunction

    def __call__(self, sigma: np.ndarray) -> np.ndarray:
        out = np.asarray(self.fn(np.asarray(sigma, dtype=float)), dtype=float)
        if out.shape not in ((), np.shape(sigma)):
            raise ValueError(
                f"Expected mode `{self.name}` to return shape {np.shape(sigma)}, got {out.shape}"
            )
        return np.broadcast_to(out, np.shape(sigma)).astype(float, copy=False)


@dataclass(frozen=True)
class ModeSet:
    """An ordered set of θ modes and stretch modes.

    Attributes
    ----------
    theta : tuple of Mode
        Modes of the tangent angle θ(s) (rad per unit participation factor).
    stretch : tuple of Mode
        Modes of the local extensibility ε(s) = l(s) − 1 (dimensionless).
    name : str
        Label used in figures and logs.
    """

    theta: tuple[Mode, ...]
    stretch: tuple[Mode, ...] = ()
    name: str = "modes"

    def __post_init__(self):
        if len(self.theta) == 0:
            raise ValueError("Expected `theta` modes to hold at least one mode, got none")
        for m in (*self.theta, *self.stretch):
            if not isinstance(m, Mode):
                raise ValueError(f"Expected every mode to be a Mode, got {type(m).__name__}")

    # -- named constructors -------------------------------------------------------------
    @classmethod
    def from_functions(
        cls,
        theta: Sequence[ModeFunction],
        stretch: Sequence[ModeFunction] = (),
        name: str = "custom",
    ) -> ModeSet:
        """Build from plain vectorised callables of σ."""
        th = tuple(Mode(f"phi{i + 1}", f) for i, f in enumerate(theta))
        st = tuple(Mode(f"psi{j + 1}", f) for j, f in enumerate(stretch))
        return cls(th, st, name)

    @classmethod
    def paper_five(cls) -> ModeSet:
        """The five θ modes of the paper's FSM example (3.3.9), inextensible (l = 1).

        Φ1 = sin(2πσ)/2π, Φ2 = cos(2πσ)/2π, Φ3 = σ, Φ4 = cos(6πσ)/6π, Φ5 = sin(6πσ)/6π.
        The first three mainly place the end effector; the last two give room to avoid.
        """
        return cls(
            (
                Mode("sin(2πσ)/2π", lambda s: np.sin(TWO_PI * s) / TWO_PI),  # (3.3.9) Φ1
                Mode("cos(2πσ)/2π", lambda s: np.cos(TWO_PI * s) / TWO_PI),  # (3.3.9) Φ2
                Mode("σ", lambda s: s),  # (3.3.9) Φ3
                Mode("cos(6πσ)/6π", lambda s: np.cos(3 * TWO_PI * s) / (3 * TWO_PI)),  # Φ4
                Mode("sin(6πσ)/6π", lambda s: np.sin(3 * TWO_PI * s) / (3 * TWO_PI)),  # Φ5
            ),
            (),
            "paper (3.3.9)",
        )

    @classmethod
    def two_mode(cls) -> ModeSet:
        """Φ1 = sin 2πσ, Φ2 = 1 − cos 2πσ: the set with a Bessel closed form for the end point.

        With l = 1: x(L) = L sin(a2) J0(ρ), y(L) = L cos(a2) J0(ρ), ρ = sqrt(a1² + a2²).
        """
        return cls(
            (
                Mode("sin 2πσ", lambda s: np.sin(TWO_PI * s)),
                Mode("1 − cos 2πσ", lambda s: 1.0 - np.cos(TWO_PI * s)),
            ),
            (),
            "two-mode",
        )

    @classmethod
    def fourier(cls, n_theta: int, n_stretch: int = 0) -> ModeSet:
        """A Fourier set of any size, every θ mode vanishing at σ = 0 (so θ(0) = 0).

        θ modes, in order: σ, sin 2πσ, 1 − cos 2πσ, sin 4πσ, 1 − cos 4πσ, …
        Stretch modes, in order: 1, cos 2πσ, sin 2πσ, cos 4πσ, sin 4πσ, …
        """
        n_theta = count("n_theta", n_theta, 1)
        n_stretch = count("n_stretch", n_stretch, 0)
        theta = [Mode("σ", lambda s: s)]
        k = 1
        while len(theta) < n_theta:
            w = TWO_PI * k
            theta.append(Mode(f"sin {2 * k}πσ", lambda s, w=w: np.sin(w * s)))
            if len(theta) < n_theta:
                theta.append(Mode(f"1 − cos {2 * k}πσ", lambda s, w=w: 1.0 - np.cos(w * s)))
            k += 1
        stretch = [Mode("1", lambda s: np.ones_like(s))] if n_stretch else []
        k = 1
        while len(stretch) < n_stretch:
            w = TWO_PI * k
            stretch.append(Mode(f"cos {2 * k}πσ", lambda s, w=w: np.cos(w * s)))
            if len(stretch) < n_stretch:
                stretch.append(Mode(f"sin {2 * k}πσ", lambda s, w=w: np.sin(w * s)))
            k += 1
        return cls(tuple(theta), tuple(stretch), f"fourier({n_theta}, {n_stretch})")

    # -- evaluation ---------------------------------------------------------------------
    @property
    def n_theta(self) -> int:
        """Number of θ modes N_θ."""
        return len(self.theta)

    @property
    def n_stretch(self) -> int:
        """Number of stretch modes N_l."""
        return len(self.stretch)

    @property
    def size(self) -> int:
        """Total number of modes N = N_θ + N_l (length of the participation vector)."""
        return len(self.theta) + len(self.stretch)

    def theta_matrix(self, sigma) -> np.ndarray:
        """Φ_i(σ_k) of shape (k, N_θ) for σ of shape (k,) (normalised arc length)."""
        sigma = _sigma(sigma)
        return np.stack([m(sigma) for m in self.theta], axis=-1)

    def stretch_matrix(self, sigma) -> np.ndarray:
        """Ψ_j(σ_k) of shape (k, N_l) for σ of shape (k,); (k, 0) when inextensible."""
        sigma = _sigma(sigma)
        if not self.stretch:
            return np.zeros((sigma.size, 0))
        return np.stack([m(sigma) for m in self.stretch], axis=-1)

    def check_factors(self, a, name: str = "a") -> np.ndarray:
        """Validate a participation vector: finite, shape (N,). Returns a float copy."""
        return finite_array(name, a, (self.size,)).copy()

    def zeros(self) -> np.ndarray:
        """The zero participation vector, shape (N,)."""
        return np.zeros(self.size)


@dataclass(frozen=True)
class ModalShape:
    """A backbone shape in modal form: the pair (mode set, participation factors ``a``).

    ``a`` has shape (N,) with θ factors first (rad) then stretch factors (dimensionless).
    """

    modes: ModeSet
    a: np.ndarray

    def __post_init__(self):
        if not isinstance(self.modes, ModeSet):
            raise ValueError(f"Expected `modes` to be a ModeSet, got {type(self.modes).__name__}")
        a = self.modes.check_factors(self.a)
        a.setflags(write=False)
        object.__setattr__(self, "a", a)

    def theta(self, sigma) -> np.ndarray:
        """θ(σ) (rad) of shape (k,) for σ of shape (k,)."""
        return self.modes.theta_matrix(sigma) @ self.a[: self.modes.n_theta]

    def stretch(self, sigma) -> np.ndarray:
        """l(σ) = 1 + ε(σ) (dimensionless) of shape (k,) for σ of shape (k,)."""
        return 1.0 + self.modes.stretch_matrix(sigma) @ self.a[self.modes.n_theta :]
