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


@dataclass(frozen=True)
class TimeSearch:
    """The bracket a minimum-time search ended with (:func:`ddp_baseline.minimum_time`).

    Attributes:
        feasible_tof_s: The shortest time of flight solved to a converged transfer [s] (the
            result's ``scenario.tof_s``); ``nan`` when no time tried was feasible.
        infeasible_tof_s: The longest time below it at which no transfer was found [s]
            (``nan`` when none was tried).
        certificate: The evidence at :attr:`infeasible_tof_s` that the bound cannot reach
            the target in that time (:class:`Certificate`); ``None`` when the solve there
            failed without one: the bracket's lower end is then not proven.
        solves: ``(tof_s, outcome)`` of every fixed-time solve, in the order solved.
        rel_tol: The relative width of the bracket the search aimed at.
    """

    feasible_tof_s: float
    infeasible_tof_s: float
    certificate: Certificate | None
    solves: tuple[tuple[float, Outcome], ...]
    rel_tol: float

    @property
    def certified(self) -> bool:
        """Whether the bracket's lower end is certified infeasible."""
        return self.certificate is not None

    @property
    def gap_s(self) -> float:
        """``feasible_tof_s - infeasible_tof_s`` [s]: how far the minimum time can lie below
        the result's (``nan`` without a bracket)."""
        return self.feasible_tof_s - self.infeasible_tof_s

    @property
    def rel_gap(self) -> float:
        """:attr:`gap_s` relative to :attr:`feasible_tof_s`."""
        return self.gap_s / self.feasible_tof_s

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``nan`` as ``None``)."""
        def number(v: float) -> float | None:
            return None if math.isnan(v) else v

        return {"feasible_tof_s": number(self.feasible_tof_s), "infeasible_tof_s": number(self.infeasible_tof_s),
                "certificate": None if self.certificate is None else self.certificate.to_dict(),
                "solves": [[t, o.value] for t, o in self.solves], "rel_tol": self.rel_tol}

    @classmethod
    def from_dict(cls, data: Any) -> "TimeSearch":
        """The inverse of :meth:`to_dict`; ``ValueError`` naming the field for bad data."""
        names = ("feasible_tof_s", "infeasible_tof_s", "certificate", "solves", "rel_tol")
        if not isinstance(data, dict) or set(data) != set(names):
            raise ValueError(f"time_search must be an object with the fields {sorted(names)}, got {data!r}")
        ends = {}
        for name in ("feasible_tof_s", "infeasible_tof_s"):
            value = data[name]
            if value is not None and not (is_real(value) and value > 0):
                raise ValueError(f"time_search.{name} must be a number > 0 or null, got {value!r}")
            ends[name] = math.nan if value is None else float(value)
        if not (is_real(data["rel_tol"]) and 0 < data["rel_tol"] < 1):
            raise ValueError(f"time_search.rel_tol must be a number in (0, 1), got {data['rel_tol']!r}")
        solves = data["solves"]
        outcomes = [o.value for o in Outcome]
        if not isinstance(solves, list) or not all(
                isinstance(s, list) and len(s) == 2 and is_real(s[0]) and s[0] > 0 and s[1] in outcomes
                for s in solves):
            raise ValueError(f"time_search.solves must be a list of [tof_s > 0, one of {outcomes}] pairs, "
                             f"got {solves!r}")
        certificate = None if data["certificate"] is None else Certificate.from_dict(data["certificate"])
        return cls(ends["feasible_tof_s"], ends["infeasible_tof_s"], certificate,
                   tuple((float(t), Outcome(o)) for t, o in solves), float(data["rel_tol"]))
