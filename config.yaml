# allanflow configuration: sensors, the sessions recorded with them, and the analysis settings.
# Validated against workflow/schemas/config.schema.yaml before any job runs.
sensors:
  mpu6050:
    model: InvenSense MPU6050 (STM32 over I2C, serial log)
    format: mpu6050-serial
    accel_range_g: 2
    gyro_range_dps: 250
    datasheet:              # InvenSense PS-MPU-6000A: accel noise PSD, gyro rate noise spectral density
      accel: {N: 400}       # µg/√Hz
      gyro: {N: 0.005}      # deg/s/√Hz
  a302ex:
    model: Beetech A302EX (BeeData export)
    format: beedata

sessions:
  mpu6050_a:
    sensor: mpu6050
    raw: raw/mpu6050_a.log.gz
    warmup: 3600            # the study's fixed 1 h warm-up
    label: "bench 1, unit A"
  mpu6050_b:
    sensor: mpu6050
    raw: raw/mpu6050_b.log.gz
    warmup: auto
    label: "bench 1, unit B"
  a302ex_a:
    sensor: a302ex
    raw: raw/a302ex_a.txt.gz
    warmup: 3600
    label: "node 1221, Chinese export (GB18030)"
  a302ex_b:
    sensor: a302ex
    raw: raw/a302ex_b.txt.gz
    warmup: auto
    label: "node 1222, English export, mg"

allan:
  taus: 10                  # points per decade
