/*
 * rig_config.h -- what this rig is: the values IDENTIFY reports and the firmware enforces,
 * and the servo calibration.  The defaults are the reference rig of config/balancer.yaml
 * (100 mm plate, 2.5 mm beam pitch, 41 x 41 beams, servo limit 0.30 rad, 5 rad/s).
 */
#ifndef BAL_RIG_CONFIG_H
#define BAL_RIG_CONFIG_H

#define RIG_GRID_PITCH_UM 2500UL
#define RIG_GRID_BEAMS_X 41u
#define RIG_GRID_BEAMS_Y 41u
#define RIG_SERVO_ANGLE_MAX_URAD 300000UL   /* 0.30 rad */
#define RIG_SERVO_SLEW_MAX_URAD_S 5000000UL /* 5 rad/s */
#define RIG_WATCHDOG_US 100000UL            /* the spec's 100 ms */
#define RIG_SCAN_PERIOD_US 5000UL           /* 200 Hz */
#define RIG_SCAN_RATE_MHZ 200000UL
#define RIG_PWM_PERIOD_US 20000UL           /* 50 Hz servo frames: Timer1's TOP (hw.c) */
/* The beams are read at the scan instant and reported at once. */
#define RIG_LATENCY_SCANS 0u

/* Servo pulse = centre + sign * angle * us_per_rad, clamped to [min, max] us.  A typical
 * hobby servo turns about 90 degrees (1.571 rad) for 1000 us of pulse: 637 us/rad.  Trim
 * the centres so that both angles 0 give a level plate. */
#define SERVO_X_CENTRE_US 1500L
#define SERVO_Y_CENTRE_US 1500L
#define SERVO_X_SIGN 1
#define SERVO_Y_SIGN 1
#define SERVO_US_PER_RAD 637L
#define SERVO_MIN_US 900L
#define SERVO_MAX_US 2100L

#endif
