"""Export: a session's noise terms as the files estimators and calibration tools read.

Every file is written from one table of four numbers per sensor kind (see :func:`estimator_terms`):

- white-noise density  sigma_n = N   (m/s^2/sqrt(Hz) = m/s^1.5; rad/s/sqrt(Hz) = rad/s^0.5)
- bias random walk      sigma_b = K   (m/s^3/sqrt(Hz) = m/s^2.5; rad/s^2/sqrt(Hz) = rad/s^1.5)

These are the continuous-time densities of Kalibr's IMU noise model (kalibr wiki "IMU Noise Model"),
which OpenVINS, VINS-Mono/Fusion (``acc_n gyr_n acc_w gyr_w``) and ORB-SLAM3 (``IMU.Noise* IMU.*Walk``)
take as they are. Per kind the largest value over its axes is written (a filter must not trust the
quietest axis); a term the record cannot resolve enters with its 95 % upper bound, so a random walk is
never zero. Each value may be multiplied by the session's documented inflation factors
(``export: {inflate_noise, inflate_walk}``), as users do to cover unmodelled errors.

Discrete time at the sample rate f = 1/dt (Kalibr wiki, and what an EKF stepping every sample uses):
    sigma_nd = sigma_n * sqrt(f)        (white noise, one sample's standard deviation)
    sigma_bd = sigma_b * sqrt(dt)       (bias change over one sample step)

A log with no gyro channels still gets every key the tools require (Kalibr's reader rejects a missing
or non-positive one): the gyro keys then hold ``GYRO_PLACEHOLDER``, loose values that make a filter
trust no gyro, marked as such in a comment, and in discrete_noise.json by a ``placeholder`` flag per value.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from allanflow.contracts import Noise
from allanflow.domain import kind_of, worst

GYRO_PLACEHOLDER = {"N": 0.1, "K": 0.01}  # rad/s/sqrt(Hz), rad/s^2/sqrt(Hz): far above any MEMS gyro
FILES = ("kalibr_imu.yaml", "openvins_imu.yaml", "vins_imu.yaml", "orbslam3_imu.yaml", "discrete_noise.json")

KALIBR_PARAMETERS = (  # key, sensor kind, term, unit
    ("accelerometer_noise_density", "accel", "N", "m/s²/√Hz"),
    ("accelerometer_random_walk", "accel", "K", "m/s³/√Hz"),
    ("gyroscope_noise_density", "gyro", "N", "rad/s/√Hz"),
    ("gyroscope_random_walk", "gyro", "K", "rad/s²/√Hz"),
)


def kalibr_parameters(noise: Noise) -> list[dict]:
    """Kalibr's four parameters before inflation: per axis ``(value, is_bound)``, and the conservative
    (largest) value with its axis; ``value`` is None when the log has no axis of that kind."""
    out = []
    for key, kind, term, unit in KALIBR_PARAMETERS:
        terms = {a: t[term] for a, t in noise.axes.items() if kind_of(a) == kind}
        per_axis = {a: (c.value, False) if c.identifiable else (c.hi, True) for a, c in terms.items()}
        worst = max(per_axis, key=lambda a: per_axis[a][0]) if per_axis else None
        value, bound = per_axis[worst] if worst else (None, False)
        out.append(
            {
                "key": key,
                "unit": unit,
                "term": term,
                "per_axis": per_axis,
                "axis": worst,
                "value": value,
                "bound": bound,
            }
        )
    return out


@dataclass(frozen=True)
class EstimatorTerms:
    """The four continuous-time densities every export is written from (SI, inflated), and their origin."""

    accel_noise: float  # m/s^2/sqrt(Hz)
    accel_walk: float  # m/s^3/sqrt(Hz)
    gyro_noise: float  # rad/s/sqrt(Hz)
    gyro_walk: float  # rad/s^2/sqrt(Hz)
    rate_hz: float
    rostopic: str
    inflate_noise: float
    inflate_walk: float
    notes: dict  # key -> comment (axis, bound, placeholder)
    placeholder: frozenset = frozenset()  # Kalibr keys holding GYRO_PLACEHOLDER: the log has no such axis
    upper_bound: frozenset = frozenset()  # Kalibr keys holding a term's 95 % upper bound: it was not resolved

    def value(self, kalibr_key: str) -> float:
        """The density Kalibr names ``kalibr_key`` (accelerometer_noise_density, ...)."""
        sensor, kind = kalibr_key.split("_", 1)
        prefix = "accel" if sensor == "accelerometer" else "gyro"
        return getattr(self, f"{prefix}_{'noise' if kind == 'noise_density' else 'walk'}")

    def discrete(self) -> dict[str, float]:
        """Discrete-time standard deviations at the sample rate (formulas in the module docstring)."""
        root_f, root_dt = math.sqrt(self.rate_hz), math.sqrt(1.0 / self.rate_hz)
        return {
            "accel_noise_std": self.accel_noise * root_f,  # m/s^2
            "accel_bias_step_std": self.accel_walk * root_dt,  # m/s^2 per sample
            "gyro_noise_std": self.gyro_noise * root_f,  # rad/s
            "gyro_bias_step_std": self.gyro_walk * root_dt,  # rad/s per sample
        }


def estimator_terms(
    noise: Noise, rate_hz: float, export: dict | None = None, rostopic: str | None = None
) -> EstimatorTerms:
    """The conservative densities of a fitted session, inflated by ``export`` (the resolved config's
    section: inflate_noise, inflate_walk), for the topic ``rostopic``; None: the schema's defaults, as for
    a config that sets neither."""
    from allanflow.runtime import config

    export = export if export is not None else config.section_defaults("export")
    rostopic = rostopic if rostopic is not None else config.session_default("rostopic")
    inflate = {"N": float(export["inflate_noise"]), "K": float(export["inflate_walk"])}
    values, notes, placeholder, upper_bound = {}, {}, set(), set()
    for p in kalibr_parameters(noise):
        if p["value"] is None:
            values[p["key"]] = GYRO_PLACEHOLDER[p["term"]]
            notes[p["key"]] = "no gyro channels in this log: placeholder that makes a filter trust no gyro"
            placeholder.add(p["key"])
            continue
        values[p["key"]] = p["value"] * inflate[p["term"]]
        if p["bound"]:
            upper_bound.add(p["key"])
        detail = ", ".join(f"{a}={v:.4e}" + (" (upper bound)" if b else "") for a, (v, b) in p["per_axis"].items())
        notes[p["key"]] = (
            f"{p['term']} of axis {p['axis']}{' (95 % upper bound)' if p['bound'] else ''}; per axis: {detail}"
        )
    return EstimatorTerms(
        accel_noise=values["accelerometer_noise_density"],
        accel_walk=values["accelerometer_random_walk"],
        gyro_noise=values["gyroscope_noise_density"],
        gyro_walk=values["gyroscope_random_walk"],
        rate_hz=float(rate_hz),
        rostopic=rostopic,
        inflate_noise=inflate["N"],
        inflate_walk=inflate["K"],
        notes=notes,
        placeholder=frozenset(placeholder),
        upper_bound=frozenset(upper_bound),
    )


def _real(value: float) -> str:
    """A float as YAML and OpenCV's FileStorage both read as a real (always with an exponent)."""
    return f"{value:.6e}"


def _header(tool: str, noise: Noise, terms: EstimatorTerms) -> list[str]:
    return [
        f"# {tool} IMU noise of session {noise.session} (allanflow, IEEE fit of the Allan deviation)",
        "# continuous-time densities: white noise = N, bias random walk = K; largest over the axes",
        f"# inflation applied: noise x{terms.inflate_noise:g}, random walk x{terms.inflate_walk:g}",
    ]


def _pairs(terms: EstimatorTerms) -> list[tuple[str, float]]:
    return [
        ("accelerometer_noise_density", terms.accel_noise),
        ("accelerometer_random_walk", terms.accel_walk),
        ("gyroscope_noise_density", terms.gyro_noise),
        ("gyroscope_random_walk", terms.gyro_walk),
    ]


def kalibr_yaml(noise: Noise, terms: EstimatorTerms) -> str:
    """Kalibr ``imu.yaml`` (read by ``kalibr_common.ImuParameters``: rostopic, update_rate, four densities)."""
    lines = _header("Kalibr", noise, terms) + [
        f"rostopic: {json.dumps(terms.rostopic)}",
        f"update_rate: {terms.rate_hz:.6f}",
    ]
    lines += [f"{key}: {_real(v)}  # {terms.notes[key]}" for key, v in _pairs(terms)]
    return "\n".join(lines) + "\n"


FRAGMENT = "# the IMU lines of the tool's settings file: merge them into yours, which holds the camera's"
IDENTITY4 = ["[1.0, 0.0, 0.0, 0.0]", "[0.0, 1.0, 0.0, 0.0]", "[0.0, 0.0, 1.0, 0.0]", "[0.0, 0.0, 0.0, 1.0]"]
IDENTITY3 = ["[1.0, 0.0, 0.0]", "[0.0, 1.0, 0.0]", "[0.0, 0.0, 1.0]"]


def openvins_yaml(noise: Noise, terms: EstimatorTerms) -> str:
    """OpenVINS ``kalibr_imu_chain.yaml`` (``imu0`` node, read with OpenCV's FileStorage, hence the
    ``%YAML:1.0`` line); intrinsics identity and ``model: kalibr``, which OpenVINS calibrates online."""
    lines = ["%YAML:1.0", *_header("OpenVINS", noise, terms), "imu0:", "  T_i_b:", *(f"    - {r}" for r in IDENTITY4)]
    lines += [f"  {key}: {_real(v)}  # {terms.notes[key]}" for key, v in _pairs(terms)]
    lines += [
        f"  rostopic: {json.dumps(terms.rostopic)}",
        "  time_offset: 0.0",
        f"  update_rate: {terms.rate_hz:.6f}",
        "  model: kalibr",
    ]
    for name in ("Tw", "R_IMUtoGYRO", "Ta", "R_IMUtoACC"):
        lines += [f"  {name}:", *(f"    - {r}" for r in IDENTITY3)]
    lines += ["  Tg:", *(f"    - {r}" for r in ("[0.0, 0.0, 0.0]",) * 3)]
    return "\n".join(lines) + "\n"


def _noted(terms: EstimatorTerms, keys: dict[str, str]) -> list[str]:
    """``key: value  # note`` lines, each key of a tool's file mapped to the Kalibr parameter it holds."""
    return [f"{key}: {_real(terms.value(kalibr_key))}  # {terms.notes[kalibr_key]}" for key, kalibr_key in keys.items()]


# each tool's key -> the Kalibr parameter it holds
VINS_KEYS = {
    "acc_n": "accelerometer_noise_density",
    "gyr_n": "gyroscope_noise_density",
    "acc_w": "accelerometer_random_walk",
    "gyr_w": "gyroscope_random_walk",
}
ORBSLAM3_KEYS = {
    "IMU.NoiseGyro": "gyroscope_noise_density",
    "IMU.NoiseAcc": "accelerometer_noise_density",
    "IMU.GyroWalk": "gyroscope_random_walk",
    "IMU.AccWalk": "accelerometer_random_walk",
}


def vins_yaml(noise: Noise, terms: EstimatorTerms, gravity: float) -> str:
    """The IMU block of a VINS-Mono/VINS-Fusion config (read with OpenCV's FileStorage)."""
    lines = [
        "%YAML:1.0",
        *_header("VINS-Mono/Fusion", noise, terms),
        FRAGMENT,
        f"imu_topic: {json.dumps(terms.rostopic)}",
    ]
    lines += _noted(terms, VINS_KEYS)
    lines.append(f"g_norm: {gravity:.6f}")
    return "\n".join(lines) + "\n"


def orbslam3_yaml(noise: Noise, terms: EstimatorTerms) -> str:
    """ORB-SLAM3's ``IMU.*`` settings (OpenCV FileStorage YAML; every value a real, as its reader demands)."""
    lines = [
        "%YAML:1.0",
        *_header("ORB-SLAM3", noise, terms),
        FRAGMENT + " (IMU.T_b_c1 comes from your calibration)",
        "# File.version 1.0: the settings reader that takes IMU.Frequency as a real (the older one wants an integer)",
        'File.version: "1.0"',
    ]
    lines += _noted(terms, ORBSLAM3_KEYS)
    lines.append(f"IMU.Frequency: {terms.rate_hz:.6f}")
    return "\n".join(lines) + "\n"


# discrete_noise.json's discrete-time values -> the Kalibr parameter each is computed from
DISCRETE_SOURCES = {
    "accel_noise_std": "accelerometer_noise_density",
    "accel_bias_step_std": "accelerometer_random_walk",
    "gyro_noise_std": "gyroscope_noise_density",
    "gyro_bias_step_std": "gyroscope_random_walk",
}


def discrete_noise(noise: Noise, terms: EstimatorTerms) -> dict:
    """discrete_noise.json: the four discrete-time standard deviations at the sample rate, with the
    continuous densities they come from and the formulas, and per value (discrete and continuous) two
    flags a program reads: ``placeholder`` (no axis of that kind in the log: a loose value that makes a
    filter trust none) and ``upper_bound`` (the term was not resolved: its 95 % upper bound)."""
    sources = DISCRETE_SOURCES | {key: key for key in DISCRETE_SOURCES.values()}
    return {
        "session": noise.session,
        "rate_hz": terms.rate_hz,
        "dt_s": 1.0 / terms.rate_hz,
        "discrete": terms.discrete(),
        "units": {
            "accel_noise_std": "m/s^2",
            "accel_bias_step_std": "m/s^2",
            "gyro_noise_std": "rad/s",
            "gyro_bias_step_std": "rad/s",
        },
        "continuous": dict(_pairs(terms)),
        "formulas": {"noise_std": "density * sqrt(rate_hz)", "bias_step_std": "random_walk * sqrt(1 / rate_hz)"},
        "inflation": {"noise": terms.inflate_noise, "walk": terms.inflate_walk},
        "notes": terms.notes,
        "placeholder": {name: source in terms.placeholder for name, source in sources.items()},
        "upper_bound": {name: source in terms.upper_bound for name, source in sources.items()},
    }


def run(noise_path: str, qc_path: str, settings: dict, out_dir: str) -> list[Path]:
    """The export stage: noise.json + qc.json -> the five files of FILES in ``out_dir``."""
    from allanflow.contracts import QC, DiscreteNoise
    from allanflow.units import STANDARD_GRAVITY

    noise, qc = Noise.read(noise_path), QC.read(qc_path)
    out = Path(out_dir)
    paths = [out / name for name in FILES]
    if noise.status == "fail" or not noise.axes or not qc.rate_hz:
        reason = " ".join((noise.reason or "no noise terms were fitted").split())
        where = f" in {noise.stage}" if noise.stage else ""
        comment = "".join(ch if ch.isprintable() else "?" for ch in reason)  # one line: it cannot leave the comment
        for path in paths[:-1]:
            path.write_text(f"# no IMU noise parameters: session {settings['session']} failed{where}: {comment}\n")
        DiscreteNoise.failed(settings["session"], reason).write(paths[-1])
        return paths
    terms = estimator_terms(noise, qc.rate_hz, settings["export"], settings["rostopic"])
    gravity = float(settings["sensor"].get("gravity", STANDARD_GRAVITY))
    texts = (
        kalibr_yaml(noise, terms),
        openvins_yaml(noise, terms),
        vins_yaml(noise, terms, gravity),
        orbslam3_yaml(noise, terms),
    )
    for path, text in zip(paths, texts):
        path.write_text(text, encoding="utf-8")
    status = worst([qc.status, noise.status])  # the session's verdict, as its report and the run's end give it
    DiscreteNoise.from_json({"status": status, **discrete_noise(noise, terms)}).write(paths[-1])
    return paths
