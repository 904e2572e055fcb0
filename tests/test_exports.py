"""Exports: every file reads back in the parser its tool uses (PyYAML for Kalibr; OpenCV's FileStorage for
OpenVINS, VINS and ORB-SLAM3, which read their configs with it) and holds the right values."""

from __future__ import annotations

import json
import math

import pytest
import yaml
from allanflow.contracts import QC, Noise
from allanflow.domain import ACCEL_AXES
from allanflow.export import estimators

cv2 = pytest.importorskip("cv2")

ACC = {"N": 2e-3, "K": 3e-5}
NOISE = {
    "session": "s1",
    "sensor": "mpu",
    "confidence": 0.95,
    "method": "ieee",
    "status": "pass",
    "axes": {
        "ax": {
            "N": {"value": 1e-3, "lo": 9e-4, "hi": 1.1e-3, "identifiable": True, "unit": "m/s^2/sqrt(Hz)"},
            "K": {"value": 1e-5, "lo": 8e-6, "hi": 1.2e-5, "identifiable": True, "unit": "m/s^3/sqrt(Hz)"},
        },
        "ay": {
            "N": {"value": ACC["N"], "lo": 1.9e-3, "hi": 2.1e-3, "identifiable": True, "unit": "m/s^2/sqrt(Hz)"},
            "K": {"value": 0.0, "lo": 0.0, "hi": ACC["K"], "identifiable": False, "unit": "m/s^3/sqrt(Hz)"},
        },
        "gx": {
            "N": {"value": 1e-4, "lo": 9e-5, "hi": 1.1e-4, "identifiable": True, "unit": "rad/s/sqrt(Hz)"},
            "K": {"value": 1e-6, "lo": 8e-7, "hi": 1.2e-6, "identifiable": True, "unit": "rad/s^2/sqrt(Hz)"},
        },
    },
}
KALIBR_KEYS = {
    "rostopic",
    "update_rate",
    "accelerometer_noise_density",
    "accelerometer_random_walk",
    "gyroscope_noise_density",
    "gyroscope_random_walk",
}  # what kalibr_common.ImuParameters reads


def export(folder, noise: dict, qc_status: str = "pass"):
    """The export stage on ``noise`` and a qc.json of ``qc_status`` at 200 Hz, written in ``folder``."""
    (folder / "noise.json").write_text(json.dumps(noise))
    QC("s1", "mpu", qc_status, (), 200.0, 1000, 0.0, ()).write(folder / "qc.json")
    settings = {
        "session": "s1",
        "sensor": {},
        "rostopic": "/bench/imu",
        "export": {"inflate_noise": 2.0, "inflate_walk": 1.0},
    }
    estimators.run(str(folder / "noise.json"), str(folder / "qc.json"), settings, str(folder))
    return folder


@pytest.fixture
def written(tmp_path):
    return export(tmp_path, NOISE)


def cv_read(path):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    return fs


def test_kalibr_file_has_every_key_imu_parameters_reads(written):
    data = yaml.safe_load((written / "kalibr_imu.yaml").read_text())
    assert set(data) == KALIBR_KEYS
    assert data["rostopic"] == "/bench/imu" and data["update_rate"] == 200.0
    assert data["accelerometer_noise_density"] == pytest.approx(2 * ACC["N"], rel=1e-6)  # largest axis, inflated
    assert data["accelerometer_random_walk"] == pytest.approx(ACC["K"], rel=1e-6)  # the bound of ay, not 0
    assert data["gyroscope_noise_density"] == pytest.approx(2e-4, rel=1e-6)
    assert all(data[k] > 0 for k in KALIBR_KEYS - {"rostopic"})  # Kalibr rejects a non-positive value


def test_openvins_chain_reads_in_filestorage(written):
    fs = cv_read(written / "openvins_imu.yaml")  # held: its nodes point into it
    imu0 = fs.getNode("imu0")
    assert imu0.getNode("accelerometer_noise_density").real() == pytest.approx(2 * ACC["N"], rel=1e-6)
    assert imu0.getNode("gyroscope_random_walk").real() == pytest.approx(1e-6, rel=1e-6)
    assert imu0.getNode("rostopic").string() == "/bench/imu"
    assert imu0.getNode("update_rate").real() == 200.0
    assert imu0.getNode("model").string() == "kalibr"
    assert imu0.getNode("T_i_b").at(2).at(2).real() == 1.0 and imu0.getNode("Tg").at(0).at(0).real() == 0.0


def test_vins_keys_read_in_filestorage(written):
    fs = cv_read(written / "vins_imu.yaml")
    values = {k: fs.getNode(k).real() for k in ("acc_n", "gyr_n", "acc_w", "gyr_w", "g_norm")}
    assert values == pytest.approx({"acc_n": 4e-3, "gyr_n": 2e-4, "acc_w": 3e-5, "gyr_w": 1e-6, "g_norm": 9.80665})
    assert fs.getNode("imu_topic").string() == "/bench/imu"


def test_orbslam3_settings_are_reals_in_filestorage(written):
    fs = cv_read(written / "orbslam3_imu.yaml")
    nodes = {k: fs.getNode(f"IMU.{k}") for k in ("NoiseGyro", "NoiseAcc", "GyroWalk", "AccWalk", "Frequency")}
    assert all(n.isReal() for n in nodes.values())  # ORB-SLAM3's readParameter<float> demands reals
    assert nodes["NoiseAcc"].real() == pytest.approx(4e-3, rel=1e-6)
    assert nodes["AccWalk"].real() == pytest.approx(3e-5, rel=1e-6)
    assert nodes["Frequency"].real() == 200.0
    # ORB-SLAM3 1.0 (System.cc) reads a file with File.version "1.0" through Settings, whose
    # readParameter<float> takes the real IMU.Frequency; without it the older parser demands an integer
    version = fs.getNode("File.version")
    assert version.isString() and version.string() == "1.0"


def test_discrete_noise_follows_the_sample_rate(written):
    data = json.loads((written / "discrete_noise.json").read_text())
    assert data["discrete"]["accel_noise_std"] == pytest.approx(4e-3 * math.sqrt(200.0))
    assert data["discrete"]["gyro_bias_step_std"] == pytest.approx(1e-6 / math.sqrt(200.0))


def test_accelerometer_only_log_gets_placeholder_gyro_keys(tmp_path):
    noise = Noise.from_json({**NOISE, "axes": {a: t for a, t in NOISE["axes"].items() if a in ACCEL_AXES}})
    terms = estimators.estimator_terms(noise, 100.0)
    data = yaml.safe_load(estimators.kalibr_yaml(noise, terms))
    assert set(data) == KALIBR_KEYS and data["rostopic"] == "/imu0"
    assert data["gyroscope_noise_density"] == estimators.GYRO_PLACEHOLDER["N"]
    assert "placeholder" in estimators.kalibr_yaml(noise, terms)
    flags = estimators.discrete_noise(noise, terms)["placeholder"]
    gyro = {"gyro_noise_std", "gyro_bias_step_std", "gyroscope_noise_density", "gyroscope_random_walk"}
    assert flags == {
        name: name in gyro for name in (*estimators.DISCRETE_SOURCES, *estimators.DISCRETE_SOURCES.values())
    }


def test_discrete_noise_flags_each_value_a_program_must_not_trust_as_measured(written):
    data = json.loads((written / "discrete_noise.json").read_text())
    values = set(data["discrete"]) | set(data["continuous"])
    assert set(data["placeholder"]) == set(data["upper_bound"]) == values
    assert not any(data["placeholder"].values())  # the log has gyro axes: nothing is a placeholder
    # ay's K was not resolved and is the largest accel walk: its upper bound, flagged; the gyro's K was resolved
    bounds = {name for name, flag in data["upper_bound"].items() if flag}
    assert bounds == {"accelerometer_random_walk", "accel_bias_step_std"}
    from allanflow.contracts import DiscreteNoise

    DiscreteNoise.check_json(data)


def test_failed_session_writes_files_that_say_why(tmp_path):
    Noise.failed("s", "mpu", "file is empty", stage="ingest").write(tmp_path / "noise.json")
    QC.failed("s", "mpu", "file is empty", stage="ingest").write(tmp_path / "qc.json")
    paths = estimators.run(str(tmp_path / "noise.json"), str(tmp_path / "qc.json"), {"session": "s"}, str(tmp_path))
    assert "file is empty" in paths[0].read_text()
    assert json.loads(paths[-1].read_text())["status"] == "fail"


@pytest.mark.parametrize(
    ("qc_status", "noise_status", "status"),
    [("pass", "pass", "pass"), ("warn", "pass", "warn"), ("pass", "warn", "warn")],
)
def test_discrete_noise_carries_the_sessions_verdict(tmp_path, qc_status, noise_status, status):
    export(tmp_path, NOISE | {"status": noise_status}, qc_status)
    assert json.loads((tmp_path / "discrete_noise.json").read_text())["status"] == status
