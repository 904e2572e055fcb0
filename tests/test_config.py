"""Config: a bad config stops with one line naming the key or the path."""

from __future__ import annotations

import copy

import pytest
from allanflow.config import ConfigError, session_settings, validate

GOOD = {
    "sensors": {"mpu": {"format": "mpu6050-serial", "accel_range_g": 2}},
    "sessions": {"s1": {"sensor": "mpu", "raw": "raw/mpu6050_a.log.gz"}},
}


def broken(path: list, value=None, delete: bool = False) -> dict:
    cfg = copy.deepcopy(GOOD)
    node = cfg
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return cfg


@pytest.mark.parametrize(
    ("cfg", "message"),
    [
        (broken(["sessions", "s1", "colour"], "red"), "unknown key 'colour' under sessions.s1"),
        (broken(["sessions", "s1", "sensor"], "nope"), "sessions.s1.sensor: unknown sensor 'nope'"),
        (broken(["sessions", "s1", "raw"], "raw/missing.log"), "sessions.s1.raw: file not found: raw/missing.log"),
        (broken(["sensors", "mpu", "format"], delete=True), "sensors.mpu: 'format' is a required property"),
        (broken(["sensors", "mpu", "accel_range_g"], 3), "sensors.mpu.accel_range_g"),
        (broken(["sessions", "s1", "warmup"], "soon"), "sessions.s1.warmup"),
        (broken(["sessions", "bad id!"], {"sensor": "mpu", "raw": "x"}), "may only hold"),
        (broken(["allan"], {"taus": "weekly"}), "allan.taus"),
        (broken(["sensors", "csv1"], {"format": "csv"}), "sensors.csv1.columns: required for format csv"),
    ],
)
def test_bad_config_gives_one_line_naming_the_key(repo, monkeypatch, cfg, message):
    monkeypatch.chdir(repo)
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_good_config_and_settings(repo, monkeypatch):
    monkeypatch.chdir(repo)
    validate(GOOD)
    settings = session_settings(GOOD, "s1")
    assert settings["warmup"] == "auto" and settings["taus"] == 10 and settings["sensor"]["format"] == "mpu6050-serial"


def test_session_settings_carry_min_kept_s_rostopic_and_export(repo):
    cfg = copy.deepcopy(GOOD)
    cfg["qc"] = {"min_kept_s": 900, "gap_factor": 3}
    cfg["sessions"]["s1"] |= {"min_kept_s": 120, "rostopic": "/bench/imu"}
    cfg["export"] = {"inflate_noise": 10}
    cfg["fail_run_on"] = "warn"
    validate(cfg, base_dir=repo)
    settings = session_settings(cfg, "s1")
    assert settings["qc"] == {"min_kept_s": 120, "gap_factor": 3} and cfg["qc"]["min_kept_s"] == 900
    assert settings["rostopic"] == "/bench/imu" and settings["export"] == {"inflate_noise": 10}
    assert session_settings(GOOD, "s1")["rostopic"] == "/imu0"


def test_csv_preset_replaces_columns_and_is_csv_only(repo):
    cfg = copy.deepcopy(GOOD)
    cfg["sensors"]["phone"] = {"format": "csv", "preset": "phyphox", "datasheet": {"accel": {"N": 150}}}
    validate(cfg, base_dir=repo)
    cfg["sensors"]["mpu"]["preset"] = "arduino"
    with pytest.raises(ConfigError, match=r"sensors\.mpu\.preset: only for format csv"):
        validate(cfg, base_dir=repo)
