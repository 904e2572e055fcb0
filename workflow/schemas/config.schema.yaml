$schema: "https://json-schema.org/draft/2020-12/schema"
title: allanflow configuration
description: Sensors, the sessions recorded with them, and the analysis settings.
type: object
additionalProperties: false
required: [sensors, sessions]
properties:
  sensors:
    type: object
    minProperties: 1
    propertyNames: {pattern: "^[A-Za-z0-9_.-]+$"}
    additionalProperties:
      type: object
      additionalProperties: false
      required: [format]
      properties:
        model: {type: string, description: "free text, shown in reports"}
        format: {enum: [mpu6050-serial, beedata, csv]}
        dialect:
          enum: [auto, csv-header, i2cdevlib, numbers]
          description: "mpu6050-serial only; auto-detected by default"
        accel_range_g: {enum: [2, 4, 8, 16], description: "full scale; sets LSB/g for raw counts"}
        gyro_range_dps: {enum: [250, 500, 1000, 2000]}
        accel_unit: {enum: [raw, m/s^2, g, mg], description: "raw = int16 counts (mpu6050-serial default)"}
        gyro_unit: {enum: [raw, rad/s, deg/s]}
        time_unit: {enum: [ms, us, s], description: "unit of a leading timestamp in the numbers dialect"}
        time_unit_s: {type: number, exclusiveMinimum: 0, description: "csv: seconds per unit of the t column"}
        rate_hz: {type: number, exclusiveMinimum: 0, description: "nominal rate; required without timestamps"}
        gravity: {type: number, minimum: 9.7, maximum: 9.9, description: "local gravity in m/s^2"}
        preset:
          enum: [phyphox, sensor-logger, arduino]
          description: "csv only: the column names, units and clock of a common export, no columns: needed"
        decimal:
          enum: [".", ","]
          description: "csv only: decimal mark (auto: a comma when the delimiter is ';' and values hold commas)"
        datasheet:
          type: object
          additionalProperties: false
          description: "datasheet values shown beside the fit, in engineers' units (README: Units)"
          properties:
            accel:
              type: object
              additionalProperties: false
              properties: {Q: {type: number}, N: {type: number}, B: {type: number}, K: {type: number}, R: {type: number}}
            gyro:
              type: object
              additionalProperties: false
              properties: {Q: {type: number}, N: {type: number}, B: {type: number}, K: {type: number}, R: {type: number}}
        columns:
          type: object
          additionalProperties: false
          required: [ax]
          properties:
            t: {type: string}
            ax: {type: string}
            ay: {type: string}
            az: {type: string}
            gx: {type: string}
            gy: {type: string}
            gz: {type: string}
            temp: {type: string}
  sessions:
    type: object
    minProperties: 1
    propertyNames: {pattern: "^[A-Za-z0-9_.-]+$"}
    additionalProperties:
      type: object
      additionalProperties: false
      required: [sensor, raw]
      properties:
        sensor: {type: string}
        raw: {type: string}
        warmup:
          oneOf:
            - {type: number, minimum: 0}
            - {const: auto}
          default: auto
        label: {type: string}
        rostopic: {type: string, default: /imu0, description: "IMU topic written into the Kalibr, OpenVINS and VINS files"}
        min_kept_s:
          type: number
          minimum: 0
          description: "least recording kept after the warm-up, s (overrides qc.min_kept_s; default 600)"
  fail_run_on:
    enum: [fail, warn, never]
    default: fail
    description: "when the run's exit status is non-zero: a session failed (default), failed or warned, never"
  export:
    type: object
    additionalProperties: false
    properties:
      inflate_noise: {type: number, minimum: 1, description: "factor on the white-noise densities of the exports"}
      inflate_walk: {type: number, minimum: 1, description: "factor on the random walks of the exports"}
  allan:
    type: object
    additionalProperties: false
    properties:
      taus:
        oneOf:
          - {enum: [octave, decade, all]}
          - {type: integer, minimum: 1, maximum: 100}
        default: 10
      kinds:
        type: array
        items: {enum: [standard, overlapping, modified, hadamard, overlapping_hadamard, total]}
        description: "extra kinds written to allan_kinds.parquet; allan.parquet is always overlapping"
  fit:
    type: object
    additionalProperties: false
    properties:
      methods:
        type: array
        items: {enum: [ieee, slopes, paper]}
      seed: {type: integer, minimum: 0}
  qc:
    type: object
    additionalProperties: false
    properties:
      gap_factor: {type: number, exclusiveMinimum: 1}
      gap_fill_max_samples: {type: integer, minimum: 0}
      max_warmup_share: {type: number, minimum: 0, maximum: 0.95}
      reject_warn_share: {type: number, minimum: 0, maximum: 1}
      reject_fail_share: {type: number, minimum: 0, maximum: 1}
      jitter_warn_share: {type: number, minimum: 0}
      clock_warn_ppm: {type: number, minimum: 0}
      gravity_warn_share: {type: number, minimum: 0}
      gravity_fail_share: {type: number, minimum: 0}
      spike_mads: {type: number, exclusiveMinimum: 0}
      stuck_min_s: {type: number, minimum: 0}
      motion_factor: {type: number, exclusiveMinimum: 1}
      min_kept_s: {type: number, minimum: 0}
      policy:
        type: object
        additionalProperties: {enum: [pass, warn, fail]}
