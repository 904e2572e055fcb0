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
      jitter_off_warn_share: {type: number, minimum: 0, maximum: 1, default: 0.25, description: "warn when more intervals than this share are over 1 % off the nominal"}
      rate_fail_factor: {type: number, exclusiveMinimum: 1, default: 1.5, description: "fail when the timestamps' rate and the declared rate_hz differ by more than this factor"}
      held_warn_share: {type: number, minimum: 0, maximum: 1, default: 0.01, description: "warn when more samples than this share repeat the previous one on every axis"}
      lowpass_r1_tolerance: {type: number, exclusiveMinimum: 0, maximum: 1.5, default: 0.2, description: "warn (low-pass filtered output) when the lag-1 autocorrelation of first differences exceeds -0.5 by more"}
      reorient_deg: {type: number, exclusiveMinimum: 0, default: 2.0, description: "still minutes whose gravity points further apart are a reorientation"}
      temp_span_warn_c: {type: number, minimum: 0, default: 2.0, description: "warn when the analysed stretch's block-mean temperature spans more (degC)"}
      temp_span_fail_c: {type: number, minimum: 0, default: 40.0, description: "fail beyond this span (degC)"}
      temp_ramp_warn_c_per_h: {type: number, minimum: 0, default: 1.0, description: "warn when the steepest ramp over a tenth of the stretch is faster (degC/h)"}
      remove_temperature: {type: boolean, default: false, description: "remove each axis' fitted temperature term before the Allan stage"}
      policy:
        type: object
        additionalProperties: {enum: [pass, warn, fail]}
