"""What a solve ended with, as data: the :class:`Outcome`, the :class:`Certificate` of an
infeasible target and the :class:`Attempt` of every sub-problem solved on the way.

:attr:`DDPResult.status <ddp_baseline.DDPResult.status>` is the readable text made from the
same facts; programs read these instead (rewording a message must not reclassify a case).
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass
from typing import Any

from orbit_env.validation import is_real


class Outcome(enum.StrEnum):
    """The three classes of a solve (a string enum: ``Outcome.CONVERGED == "converged"``, and
    it prints as its value)."""

    CONVERGED = "converged"  #: every sub-problem met its tolerances
    INFEASIBLE = "infeasible"  #: the bound cannot reach the target: see the :class:`Certificate`
    FAILED = "failed"  #: neither: see the :class:`Attempt` s


class CertificateKind(enum.StrEnum):
    """The evidence that a thrust bound cannot reach the target."""

    #: The bound-relaxed optimum costs more than ``u_max_N^2 tof_s``, the most any control
    #: within the bound spends (certain as far as that optimum is the global one).
    ENERGY = "energy"
    #: A step of the continuation on the bound ended with every stage on its bound at a
    #: first-order stationary point of the violation (local).
    SATURATION = "saturation"
    #: The violation minimised with every stage on ``u_max_N`` stopped at a first-order
    #: stationary point (local).
    RESTORATION = "restoration"
    #: Read from a result file written before certificates were recorded: its status says
    #: infeasible, the evidence is only in that text.
    UNRECORDED = "unrecorded"


@dataclass(frozen=True)
class Certificate:
    """Why a bounded target is out of reach.

    Attributes:
        kind: The evidence (:class:`CertificateKind`).
        bound_N: The thrust bound at which it holds [N] (``u_max_N``, or a larger bound of
            the continuation, whose reach contains ``u_max_N``'s).
        relaxed_peak_N, relaxed_rms_N: The bound-relaxed optimum's largest and RMS thrust
            [N] (``nan`` when unrecorded).
        relaxed_cost_N2s: Its cost [N^2 s] (the energy argument; ``nan`` otherwise).
        violation: ``max |psi|`` (adimensional) at the control that certifies (``nan`` for
            the energy argument).
        measure: Its first-order stationarity measure (``nan`` for the energy argument).
        solved_down_to_N: The smallest bound the continuation solved [N] (``nan`` if it did
            not run).
    """

    kind: CertificateKind
    bound_N: float
    relaxed_peak_N: float = math.nan
    relaxed_rms_N: float = math.nan
    relaxed_cost_N2s: float = math.nan
    violation: float = math.nan
    measure: float = math.nan
    solved_down_to_N: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``nan`` as ``None``)."""
        out = asdict(self)
        out["kind"] = self.kind.value
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in out.items()}

    @classmethod
    def from_dict(cls, data: Any) -> "Certificate":
        """The inverse of :meth:`to_dict`; ``ValueError`` naming the field for bad data."""
        if not isinstance(data, dict) or set(data) != set(cls.__dataclass_fields__):
            raise ValueError(f"certificate must be an object with the fields {sorted(cls.__dataclass_fields__)}, "
                             f"got {data!r}")
        try:
            kind = CertificateKind(data["kind"])
        except ValueError:
            raise ValueError(f"certificate.kind must be one of {[k.value for k in CertificateKind]}, "
                             f"got {data['kind']!r}") from None
        values = {}
        for name in cls.__dataclass_fields__:
            if name == "kind":
                continue
            value = data[name]
            if value is not None and not is_real(value):
                raise ValueError(f"certificate.{name} must be a number or null, got {value!r}")
            values[name] = math.nan if value is None else float(value)
        return cls(kind, **values)


@dataclass(frozen=True)
class Attempt:
    """One sub-problem solved with one strategy.

    Attributes:
        phase: What was solved: ``"slow"``, ``"rendezvous j/n"``, ``"bound k (B N)"``
            (``" open loop"``, ``" from the spheres"``), as in the iteration records.
        strategy: ``""`` (the plain solve), or the fallback ``"global"``, ``"gauss-newton"``.
        first_guess: The first guess of the two-stage solve it belongs to (``"nominal"``,
            ``"tangential"``, ``"given"``), or ``""`` (the bound continuation, the
            bound-relaxed problem's own attempts carry theirs).
        reason: ``"converged"`` or why it stopped (``"line_search_failed"``,
            ``"max_iterations"``, ...; the vocabulary of :func:`ddp_baseline.solve`).
        iterations: Its DDP iterations.
        bounded: Whether it solved the problem with the scenario's thrust bound (``False``:
            the bound-relaxed problem).
        unphysical_rejected: Trial steps rejected because they left the physical orbits.
    """

    phase: str
    strategy: str
    first_guess: str
    reason: str
    iterations: int
    bounded: bool = True
    unphysical_rejected: int = 0

    @property
    def converged(self) -> bool:
        return self.reason == "converged"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Any) -> "Attempt":
        """The inverse of :meth:`to_dict`; ``ValueError`` naming the field for bad data."""
        types = {"phase": str, "strategy": str, "first_guess": str, "reason": str, "iterations": int,
                 "bounded": bool, "unphysical_rejected": int}
        if not isinstance(data, dict) or set(data) != set(types):
            raise ValueError(f"an attempt must be an object with the fields {sorted(types)}, got {data!r}")
        for name, kind in types.items():
            value = data[name]
            if not isinstance(value, kind) or (kind is int and (isinstance(value, bool) or value < 0)):
                raise ValueError(f"attempt.{name} must be of type {kind.__name__}"
                                 f"{' (>= 0)' if kind is int else ''}, got {value!r}")
        return cls(**data)
