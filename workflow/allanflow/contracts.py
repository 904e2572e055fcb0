"""Contracts between the stages: what each stage hands on, as typed, frozen classes.

One class per file (or Parquet metadata) a stage writes and a later stage, a report or a user reads:

- :class:`Checks`       ``checks.json``                 the checks stage's verdicts and segments
- :class:`QC`           ``qc.json``                     the session's verdict up to the trim, the trim and
                                                        the warm-up evidence (:class:`WarmupEvidence`)
- :class:`TrimmedMeta`  metadata of ``trimmed.parquet``
- :class:`AllanMeta`    metadata of ``allan.parquet`` and ``allan_<kind>.parquet``
- :class:`Noise`        ``noise.json``                  the fitted terms per axis
- :class:`IngestFailure` metadata of the empty ``samples.parquet`` of a file ingest could not read

Each has its JSON form (:meth:`Contract.to_json`, :meth:`Contract.from_json`), its failed form
(``failed(reason, ...)``) and a JSON Schema generated from the class (:meth:`Contract.json_schema`,
published under ``docs/schemas/``). :meth:`Contract.write` validates the JSON form against the class
before writing it, so no stage writes a file its readers cannot read.

Status words are one vocabulary (:data:`allanflow.domain.STATUSES`): ``pass``, ``warn``, ``fail``.

Cheap to import (standard library only): every stage and report imports it.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import operator
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from allanflow.domain import STATUSES, Status

SCHEMA_DRAFT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_BASE = "https://allanflow.invalid/schemas/"  # ids only: the files are in docs/schemas/
OMIT_NONE = "omit-none"  # the key is absent from the JSON form when the value is None
EMPTY_NONE = "empty-none"  # the value is written as {} when None (an object not made, e.g. no trim)


class ContractError(ValueError):
    """A JSON form does not match its contract (a bug in the writer, or a file from elsewhere)."""


def optional(omit: str = OMIT_NONE, default=None):
    """A field that may be missing: absent from the JSON form (or ``{}``, ``omit=EMPTY_NONE``) when None."""
    return field(default=default, metadata={"omit": omit})


# --- JSON text ------------------------------------------------------------------------------------


def clean(value: Any) -> Any:
    """JSON-safe copy: NaN/inf become None, numpy scalars become Python numbers, tuples lists."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: str | Path, data: dict) -> None:
    """Write ``data`` as indented, key-sorted JSON with a trailing newline (deterministic)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(clean(data), indent=2, sort_keys=True, ensure_ascii=False)
    Path(path).write_text(text + "\n", encoding="utf-8")


def read_json(path: str | Path) -> dict:
    return json.loads(Path(path).read_text(encoding="utf-8"))


# --- the machinery: JSON form, validation and schema from the class's annotations -----------------


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


_NAMES: dict[type, frozenset[str]] = {}


def _names(cls: type) -> frozenset[str]:
    if cls not in _NAMES:
        _NAMES[cls] = frozenset(f.name for f in dataclasses.fields(cls))
    return _NAMES[cls]


def _is_contract(hint) -> bool:
    return isinstance(hint, type) and issubclass(hint, Contract)


def _parts(hint) -> tuple[Any, tuple]:
    origin = typing.get_origin(hint)
    if origin is types.UnionType:
        origin = typing.Union
    return origin, typing.get_args(hint)


def _encode(value: Any) -> Any:
    if isinstance(value, Contract):
        return value.to_json()
    if isinstance(value, (list, tuple)):
        return [_encode(v) for v in value]
    if isinstance(value, dict):
        return {k: _encode(v) for k, v in value.items()}
    return value


def _decode(data: Any, hint) -> Any:
    if data is None:
        return None
    if _is_contract(hint):
        return hint.from_json(data)
    origin, args = _parts(hint)
    if origin is typing.Union:
        for arg in args:
            if _is_contract(arg) and isinstance(data, dict):
                return arg.from_json(data)
            if _is_contract(arg) or arg is type(None):
                continue
            return _decode(data, arg)
        return data
    if origin is tuple:
        return tuple(_decode(v, args[0]) for v in data)
    if origin is dict:
        return {k: _decode(v, args[1]) for k, v in data.items()}
    return data


def _check(data: Any, hint, where: str) -> None:
    """Raise ContractError unless the JSON value ``data`` is of type ``hint`` (as the schema says)."""
    if hint is Any:
        return
    if _is_contract(hint):
        hint.check_json(data, where)
        return
    origin, args = _parts(hint)
    if origin is typing.Union:
        problems = []
        for arg in args:
            try:
                _check(data, arg, where)
                return
            except ContractError as err:
                problems.append(str(err))
        raise ContractError(problems[-1] if len(problems) == 1 else f"{where}: {data!r:.80} matches none of its types")
    if origin is Literal:
        if data not in args:
            raise ContractError(f"{where}: {data!r:.80}, expected one of {', '.join(map(str, args))}")
        return
    if origin is tuple:
        if not isinstance(data, list):
            raise ContractError(f"{where}: expected a list, got {type(data).__name__}")
        if args[0] in _PLAIN and all(type(item) in _PLAIN[args[0]] for item in data):
            return  # the common case of a long list of numbers, checked in one pass
        for i, item in enumerate(data):
            _check(item, args[0], f"{where}[{i}]")
        return
    if origin is dict or hint is dict:
        if not isinstance(data, dict):
            raise ContractError(f"{where}: expected an object, got {type(data).__name__}")
        for key, item in data.items() if args else ():
            _check(item, args[1], f"{where}.{key}")
        return
    if not _is_instance(data, hint):
        raise ContractError(f"{where}: expected {getattr(hint, '__name__', hint)}, got {data!r:.80}")


_PLAIN = {float: (float, int), int: (int,), str: (str,)}


def _is_instance(data: Any, hint) -> bool:
    if hint is type(None):
        return data is None
    if isinstance(data, bool):
        return hint is bool
    if hint is float:
        return isinstance(data, (int, float))
    return isinstance(data, hint)


def _schema_of(hint, defs: dict) -> dict:
    if hint is Any:
        return {}
    if _is_contract(hint):
        if hint.__name__ not in defs:
            defs[hint.__name__] = {}  # reserved first: a contract may refer to itself
            defs[hint.__name__] = hint.object_schema(defs)
        return {"$ref": f"#/$defs/{hint.__name__}"}
    origin, args = _parts(hint)
    if origin is typing.Union:
        return {"anyOf": [_schema_of(arg, defs) for arg in args]}
    if origin is Literal:
        return {"enum": list(args)}
    if origin is tuple:
        return {"type": "array", "items": _schema_of(args[0], defs)}
    if origin is dict or hint is dict:
        return {"type": "object", **({"additionalProperties": _schema_of(args[1], defs)} if args else {})}
    simple = {str: "string", int: "integer", float: "number", bool: "boolean", type(None): "null"}
    return {"type": simple[hint]}


def contract(cls):
    """A contract class: a dataclass whose fields are set once (frozen) and compare by value. Only its
    ``__init__`` is generated; equality, repr and frozenness come from :class:`Contract`, which keeps
    importing this module cheap (a frozen dataclass generates four more functions per class)."""
    return dataclass(repr=False, eq=False)(cls)


class Contract:
    """Base of the contracts: frozen dataclasses whose annotations are their JSON form's types."""

    FILE: ClassVar[str] = ""  # the file (or metadata) it describes, for the schema's title

    def __setattr__(self, name: str, value: Any) -> None:
        if name in self.__dict__ or name not in _names(type(self)):
            raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")
        object.__setattr__(self, name, value)

    def __delattr__(self, name: str) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot delete field {name!r}")

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(getattr(self, name) == getattr(other, name) for name in _names(type(self)))

    __hash__ = None  # type: ignore[assignment] - the fields hold dicts

    def __repr__(self) -> str:
        shown = ", ".join(f"{f.name}={getattr(self, f.name)!r}" for f in dataclasses.fields(self))
        return f"{type(self).__name__}({shown})"

    def to_json(self) -> dict:
        """The JSON form (plain dicts and lists), as written to the file."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            omit = f.metadata.get("omit")
            if value is None and omit == OMIT_NONE:
                continue
            out[f.name] = {} if value is None and omit == EMPTY_NONE else _encode(value)
        return out

    @classmethod
    def _present(cls, data: Any, where: str):
        """(field, its JSON value) for each key of ``data``; a non-object, a key the contract does not
        know or a missing one is a ContractError."""
        if not isinstance(data, dict):
            raise ContractError(f"{where}: expected an object, got {type(data).__name__}")
        unknown = sorted(set(data) - _names(cls))
        if unknown:
            raise ContractError(f"{where}: unknown keys {', '.join(unknown)}")
        for f in dataclasses.fields(cls):
            if f.name in data:
                yield f, data[f.name]
            elif f.metadata.get("omit") != OMIT_NONE:
                raise ContractError(f"{where}: missing key {f.name!r}")

    @classmethod
    def from_json(cls, data: dict):
        """The object of a JSON form (its keys are not checked against their types: :meth:`check_json`)."""
        hints = _hints(cls)
        values = {}
        for f, value in cls._present(data, cls.__name__):
            empty = f.metadata.get("omit") == EMPTY_NONE and value == {}
            values[f.name] = None if empty else _decode(value, hints[f.name])
        return cls(**values)

    @classmethod
    def check_json(cls, data: Any, where: str = "") -> None:
        """Raise ContractError unless ``data`` is a valid JSON form (what :meth:`json_schema` says)."""
        where = where or cls.__name__
        hints = _hints(cls)
        for f, value in cls._present(data, where):
            omit = f.metadata.get("omit")
            if omit == EMPTY_NONE and value == {}:
                continue
            _check(value, _without_none(hints[f.name]) if omit else hints[f.name], f"{where}.{f.name}")

    @classmethod
    def object_schema(cls, defs: dict) -> dict:
        hints = _hints(cls)
        properties, required = {}, []
        for f in dataclasses.fields(cls):
            omit = f.metadata.get("omit")
            hint = _without_none(hints[f.name]) if omit else hints[f.name]
            schema = _schema_of(hint, defs)
            if omit == EMPTY_NONE:
                schema = {"anyOf": [schema, {"type": "object", "maxProperties": 0}]}
            properties[f.name] = schema
            if omit != OMIT_NONE:
                required.append(f.name)
        doc = " ".join((cls.__doc__ or "").split("\n\n")[0].split())
        return {
            "type": "object",
            "description": doc,
            "properties": properties,
            "required": required,
            "additionalProperties": False,
        }

    @classmethod
    def json_schema(cls) -> dict:
        """The JSON Schema (draft 2020-12) of the JSON form, generated from the class."""
        defs: dict = {}
        body = cls.object_schema(defs)
        defs.pop(cls.__name__, None)
        head = {"$schema": SCHEMA_DRAFT, "$id": f"{SCHEMA_BASE}{schema_file(cls)}", "title": cls.FILE}
        return head | body | ({"$defs": dict(sorted(defs.items()))} if defs else {})

    def validated_json(self) -> dict:
        """The JSON form, checked against the contract (NaN written as null must be allowed there)."""
        data = clean(self.to_json())
        type(self).check_json(data)
        return data

    def write(self, path: str | Path) -> None:
        """Validate and write the JSON form (deterministic: sorted keys, trailing newline)."""
        write_json(path, self.validated_json())

    @classmethod
    def read(cls, path: str | Path):
        return cls.from_json(read_json(path))


def _without_none(hint):
    origin, args = _parts(hint)
    if origin is typing.Union and type(None) in args:
        rest = tuple(a for a in args if a is not type(None))
        return rest[0] if len(rest) == 1 else functools.reduce(operator.or_, rest)
    return hint


def schema_file(cls: type[Contract]) -> str:
    """The name of a contract's schema under docs/schemas/ (``qc.schema.json``)."""
    return f"{cls.FILE.split('/')[-1].replace('.json', '').replace('.parquet', '').replace(' ', '-')}.schema.json"


# --- the contracts --------------------------------------------------------------------------------


@contract
class Check(Contract):
    """One check's verdict: its name (``name`` or ``name:axis``), status, value and a one-line detail."""

    name: str
    status: Status
    value: float | None
    detail: str

    @classmethod
    def failed(cls, name: str, reason: str) -> Check:
        return cls(name, "fail", None, reason)


@contract
class Segment(Contract):
    """A contiguous stretch of the record: rows [start, stop), its first and last time (s), its length."""

    start: int
    stop: int
    t_start_s: float
    t_stop_s: float
    n: int
    accel_mean: tuple[float, ...] | None = optional()  # m/s^2 per accelerometer axis (still stretches)


@contract
class Cut(Contract):
    """A stretch left out of the analysis (a reorientation, motion), from t_start_s to t_stop_s (s)."""

    t_start_s: float
    t_stop_s: float
    reason: str


@contract
class SettlingModel(Contract):
    """The fitted settling c + d t + a exp(-t / tau_s) of a channel's block means (its unit; t in s)."""

    c: float
    d: float
    a: float
    tau_s: float


@contract
class SettlingChannel(Contract):
    """A channel's warm-up evidence: its block means over time, their white-noise sigma, the model, and
    when it settles (s from the segment's start; 0 without a significant settling)."""

    block_t_s: tuple[float, ...]
    block_mean: tuple[float, ...]
    sigma_block: float | None
    settle_s: float
    model: SettlingModel | None
    wander: float | None = optional()
    significant: bool | None = optional()
    converged: bool | None = optional()  # the settling fit's time constant settled inside its search's bounds


@contract
class WarmupEvidence(Contract):
    """Why the warm-up cut is where it is: per channel its settling, and the latest over the channels (s)."""

    block_s: float
    channels: dict[str, SettlingChannel]
    settle_s: float


@contract
class TrimInfo(Contract):
    """What the trim did: the segment kept, the still stretches and cuts, the warm-up cut and its evidence,
    the kept length (s) and the kept stretch's temperature (span, ramp, bias coefficients)."""

    segment: Segment
    n_segments: int
    n_filled: int
    stretches: tuple[Segment, ...]
    cuts: tuple[Cut, ...]
    reorient_deg: float
    warmup_evidence: WarmupEvidence
    warmup_method: str
    warmup_capped: bool
    warmup_s: float
    warmup_wanted_s: float
    kept_s: float
    temperature: dict | None = optional()


@contract
class Checks(Contract):
    """checks.json: the checks stage's verdicts on an ingested record, its segments and nominal interval (s)."""

    FILE: ClassVar[str] = "checks.json"

    status: Status
    checks: tuple[Check, ...]
    segments: tuple[Segment, ...]
    nominal_dt_s: float | None
    ingest: dict = field(default_factory=dict)  # the ingest metadata of samples.parquet (header aside)
    ingest_header: dict | None = optional()
    windows: dict | None = optional()  # one-minute windows: size, moving ones, accelerometer means
    filter_time_constant_s: dict[str, float] | None = optional()
    reorient_deg: float | None = optional()
    gravity: float | None = optional()  # m/s^2, the local gravity the checks used
    stage: str | None = optional()  # where it failed
    reason: str | None = optional()

    @classmethod
    def failed(cls, reason: str, stage: str = "checks", ingest: dict | None = None) -> Checks:
        """The checks of a session that cannot be checked: one failed check saying why."""
        return cls(
            status="fail",
            checks=(Check.failed(f"{stage}_input", reason),),
            segments=(),
            nominal_dt_s=None,
            ingest=dict(ingest or {}),
            stage=stage,
            reason=reason,
        )


@contract
class QC(Contract):
    """qc.json: the session's verdict up to the trim (status, reasons of a failure, every check), its rate
    (Hz), the samples kept, the warm-up cut (s) and what the trim did."""

    FILE: ClassVar[str] = "qc.json"

    session: str
    sensor: str
    status: Status
    reasons: tuple[str, ...]
    rate_hz: float | None
    n_samples: int
    warmup_s: float | None
    checks: tuple[Check, ...]
    trim: TrimInfo | None = optional(EMPTY_NONE)
    ingest: dict = field(default_factory=dict)
    filter_time_constant_s: dict[str, float] = field(default_factory=dict)
    stage: str | None = optional()  # where it failed, when it failed before or in the trim

    @classmethod
    def failed(cls, session: str, sensor: str, reason: str, stage: str = "trim") -> QC:
        return cls(
            session=session,
            sensor=sensor,
            status="fail",
            reasons=(reason,),
            rate_hz=None,
            n_samples=0,
            warmup_s=None,
            checks=(Check.failed(f"{stage}_input", reason),),
            stage=stage,
        )

    def check(self, name: str) -> Check | None:
        """The check called ``name``, or None."""
        return next((c for c in self.checks if c.name == name), None)


@contract
class TrimmedMeta(Contract):
    """Metadata of trimmed.parquet: the trim's status, the rate (Hz) and the warm-up cut (s)."""

    FILE: ClassVar[str] = "trimmed.parquet metadata"

    status: Status
    rate_hz: float | None
    warmup_s: float | None
    stage: str | None = optional()
    reason: str | None = optional()

    @classmethod
    def failed(cls, reason: str, stage: str = "trim") -> TrimmedMeta:
        return cls("fail", None, None, stage, reason)


@contract
class AllanMeta(Contract):
    """Metadata of allan.parquet (and allan_<kind>.parquet): the kind, the tau grid asked for and made
    (averaging factors m), the rate (Hz) and the confidence of the bounds; a failure's stage and reason."""

    FILE: ClassVar[str] = "allan.parquet metadata"

    session: str
    kind: str
    status: Status
    taus: str | int | None = optional()
    confidence: float | None = optional()
    rate_hz: float | None = optional()
    m_grid: tuple[int, ...] | None = optional()
    stage: str | None = optional()
    reason: str | None = optional()

    @classmethod
    def failed(cls, session: str, reason: str, stage: str = "allan", **known) -> AllanMeta:
        return cls(session, known.pop("kind", "overlapping"), "fail", stage=stage, reason=reason, **known)


@contract
class Term(Contract):
    """A fitted noise term in SI (unit given): value and its interval; identifiable False means only the
    upper bound ``hi`` is supported by the record (``lo`` is then 0)."""

    value: float
    lo: float
    hi: float
    identifiable: bool
    unit: str
    flag: str | None = optional()  # a stage's judgement that the value is outside the model


@contract
class ExcludedRange(Contract):
    """A tau range (s) left out of an axis' fit, and why (an output filter, a region the model cannot describe)."""

    tau_lo_s: float
    tau_hi_s: float
    reason: str


@contract
class GoodnessOfFit(Contract):
    """The fit's weighted residual sum of squares over its n_points against its parametric bootstrap: the
    simulated median, the 99th percentile of the scaled chi-squared matched to the simulated draws
    (threshold) and the p-value under it, and whether it describes its curve."""

    wrss: float | None
    threshold: float | None
    median: float | None
    p_value: float
    consistent: bool
    n_points: int


@contract
class FitQuality(Contract):
    """An axis' fit: the tau range fitted (s), the ranges left out, its goodness of fit, and whether the
    five-term model describes the kept curve (if not, every term of the axis is given as a bound)."""

    excluded: tuple[ExcludedRange, ...]
    gof: GoodnessOfFit
    tau_min_s: float
    tau_max_s: float
    consistent: bool
    misfit_tau_s: tuple[float, ...] | None = optional()  # not consistent: the tau range (s) worst described
    warning: str | None = optional()  # not consistent: why every term of the axis is a bound
    notes: tuple[str, ...] | None = optional()  # e.g. N read off a τ^-1/2 region, as a bound


@contract
class Spectral(Contract):
    """An axis' white-noise level from its Welch PSD, N = sqrt(one-sided PSD / 2) in SI per sqrt(Hz), with
    its interval and the segments averaged; whether it agrees with the Allan N, and why not (or why
    there is no level)."""

    N: float | None
    lo: float | None
    hi: float | None
    segments: int
    agrees: bool | None
    reason: str | None


@contract
class TemperatureCoefficient(Contract):
    """An axis' bias temperature coefficient (unit given, e.g. m/s^2/degC) with its interval."""

    value: float | None
    lo: float | None
    hi: float | None
    unit: str


@contract
class Noise(Contract):
    """noise.json: the IEEE fit's five terms per axis with their intervals, the other methods, the fit's
    quality and warnings, the temperature coefficients; a failure's stage and reason."""

    FILE: ClassVar[str] = "noise.json"

    session: str
    sensor: str
    confidence: float
    method: str
    status: Status
    axes: dict[str, dict[str, Term]]
    methods: dict | None = optional()
    fit_quality: dict[str, FitQuality] | None = optional()
    warnings: tuple[str, ...] | None = optional()
    temperature: dict[str, TemperatureCoefficient] | None = optional()
    spectral: dict[str, Spectral] | None = optional()  # the Welch PSD's white level per axis
    excluded_axes: dict[str, str] | None = optional()
    stage: str | None = optional()
    reason: str | None = optional()

    @classmethod
    def failed(cls, session: str, sensor: str, reason: str, stage: str = "fit", confidence: float = 0.95) -> Noise:
        reason = " ".join(reason.split())  # one line: the export files carry it in a comment
        return cls(session, sensor, confidence, "ieee", "fail", {}, stage=stage, reason=reason)


@contract
class IngestFailure(Contract):
    """Metadata of the empty samples.parquet of a session whose file ingest could not read."""

    FILE: ClassVar[str] = "samples.parquet failure metadata"

    session: str
    file: str
    reason: str
    status: Literal["fail"] = "fail"
    stage: str = "ingest"

    @classmethod
    def failed(cls, session: str, file: str, reason: str, stage: str = "ingest") -> IngestFailure:
        return cls(session, file, reason, "fail", stage)


@contract
class DiscreteNoise(Contract):
    """discrete_noise.json (the export stage): the four discrete-time standard deviations at the sample
    rate (Hz; dt in s), with the continuous densities they come from, their units, the formulas, the
    inflation applied and where each value was read; per value (discrete and continuous) whether it is a
    placeholder (the log has no axis of that kind) and whether it is a 95 % upper bound (the term was not
    resolved); a failure's reason."""

    FILE: ClassVar[str] = "discrete_noise.json"

    session: str
    status: Status
    rate_hz: float | None = optional()
    dt_s: float | None = optional()
    discrete: dict[str, float | None] | None = optional()
    units: dict[str, str] | None = optional()
    continuous: dict[str, float | None] | None = optional()
    formulas: dict[str, str] | None = optional()
    inflation: dict[str, float] | None = optional()
    notes: dict[str, str] | None = optional()
    placeholder: dict[str, bool] | None = optional()
    upper_bound: dict[str, bool] | None = optional()
    reason: str | None = optional()

    @classmethod
    def failed(cls, session: str, reason: str) -> DiscreteNoise:
        return cls(session, "fail", reason=reason)


PUBLISHED: tuple[type[Contract], ...] = (Checks, QC, TrimmedMeta, AllanMeta, Noise, IngestFailure, DiscreteNoise)


def schemas() -> dict[str, dict]:
    """File name under docs/schemas/ -> the schema generated from its contract."""
    return {schema_file(c): c.json_schema() for c in PUBLISHED}


def schema_text(schema: dict) -> str:
    return json.dumps(schema, indent=2, ensure_ascii=False) + "\n"


def write_schemas(folder: str | Path) -> list[Path]:
    """Write every published schema into ``folder`` (``python -m allanflow.contracts docs/schemas``)."""
    out = []
    for name, schema in schemas().items():
        path = Path(folder) / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(schema_text(schema), encoding="utf-8")
        out.append(path)
    return out


assert STATUSES == typing.get_args(Status)

if __name__ == "__main__":
    import sys

    for written in write_schemas(sys.argv[1] if len(sys.argv) > 1 else "docs/schemas"):
        print(written)
