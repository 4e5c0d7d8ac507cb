/* The C reference TCU's calibration: the firmware's own data set, as a calibration engineer would hold it in an
 * A2L-described segment. SI units unless the name says otherwise. The values are those of the stub's
 * calibration (tcu_stub/params.toml), which is the TCU's, not the plant's: the characteristic is the supplier's
 * nominal curve, the gains were tuned on the bench. The firmware reads nothing of the plant's parameters. */
#ifndef TCU_CAL_H
#define TCU_CAL_H

#define CAL_TASK_PERIOD_US 2000u /* the cycle of TCU_ClutchCmd and MECH_Clutch */

/* clutch characteristic: capacity (Nm) over plate position (m), monotone */
#define CAL_CHAR_POINTS 8
static const double CAL_CHAR_S_M[CAL_CHAR_POINTS] = {0.0014, 0.0015, 0.0016, 0.0017, 0.0018, 0.0019, 0.0020, 0.0021};
static const double CAL_CHAR_T_NM[CAL_CHAR_POINTS] = {0.0, 41.0, 96.0, 164.0, 246.0, 342.0, 451.0, 575.0};
#define CAL_TOUCH_POINT_M 0.0014
#define CAL_TOUCH_PRESSURE_BAR 2.3

/* inner loop: pressure PI -> valve command S_CCV (-1..1) */
#define CAL_INNER_KP_PER_BAR 0.05
#define CAL_INNER_KI_PER_BAR_S 2.0
#define CAL_INNER_FILL_KP_PER_BAR 0.25 /* while filling or emptying: soft volume, full flow wanted */
/* outer loop: position PI -> pressure set point */
#define CAL_OUTER_KP_BAR_PER_M 25000.0
#define CAL_OUTER_TI_S 0.03
#define CAL_OUTER_MAX_BAR 20.0

/* pre-fill: fast fill, then a hold just above the touch pressure until the plate rests on the lining */
#define CAL_FILL_BAR 4.0
#define CAL_FILL_FAST_MARGIN_M 0.0005
#define CAL_FILL_HOLD_MARGIN_BAR 0.6
#define CAL_FILL_REST_SPEED_M_S 0.002
#define CAL_FILL_REST_TIME_S 0.006
#define CAL_FILL_REST_TOL_BAR 0.2
#define CAL_FILL_TIMEOUT_S 0.3
/* cold oil fills slower: fill pressure and timeout scaled by T_Oil */
#define CAL_OIL_POINTS 5
static const double CAL_OIL_DEGC[CAL_OIL_POINTS] = {-20.0, 0.0, 40.0, 80.0, 120.0};
static const double CAL_FILL_BAR_FACTOR[CAL_OIL_POINTS] = {1.6, 1.3, 1.05, 1.0, 1.0};
static const double CAL_FILL_TIMEOUT_FACTOR[CAL_OIL_POINTS] = {2.5, 1.8, 1.2, 1.0, 1.0};
#define CAL_EMPTY_DONE_BAR 0.5
#define CAL_EMPTY_TIMEOUT_S 0.3

#define CAL_DITHER_AMP 0.05
#define CAL_DITHER_HZ 100.0

/* shifts */
#define CAL_TORQUE_PHASE_S 0.12
#define CAL_HANDOVER_LEAD 1.1
#define CAL_HANDOVER_FRACTION 0.9
#define CAL_HANDOVER_WAIT_S 0.08
#define CAL_INERTIA_TARGET_S 0.25
#define CAL_SYNC_RPM 15.0
#define CAL_SYNC_WINDOW_S 0.12 /* the crank rings on the dual-mass flywheel: slip averaged over whole periods */
#define CAL_SYNC_HOLD_S 0.02
#define CAL_INTERVENTION_FRACTION 0.4
#define CAL_LANDING_FRACTION 0.4
#define CAL_LANDING_RESERVE 0.1
#define CAL_INERTIA_INTEGRAL_NM_PER_RPM_S 0.2
#define CAL_MIN_GEAR_TIME_S 1.0
#define CAL_CLOSED_MARGIN 1.3
#define CAL_CLOSED_OFFSET_NM 40.0
#define CAL_UP_RPM_BASE 1800.0
#define CAL_UP_RPM_SLOPE 3000.0
#define CAL_DOWN_RPM_BASE 1100.0
#define CAL_DOWN_RPM_SLOPE 1400.0
#define CAL_UP_MARGIN_RPM 100.0
#define CAL_LUG_DOWN_BELOW_RPM 1000.0
#define CAL_POWER_ON_ABOVE_NM 15.0
#define CAL_MIN_REFERENCE_NM 10.0
#define CAL_FLARE_HOLD_FRACTION 0.7
#define CAL_FINISH_HOLD_S 0.02
#define CAL_PRESELECT_HOLD_S 1.0

/* launch */
#define CAL_CREEP_NM 25.0
#define CAL_LAUNCH_RPM_BASE 1100.0
#define CAL_LAUNCH_RPM_SLOPE 1500.0
#define CAL_LAUNCH_GAIN_NM_PER_RPM 0.25
#define CAL_LOCK_RPM 60.0
#define CAL_OPEN_BELOW_KMH 3.0
#define CAL_ROLLBACK_KMH 0.3
#define CAL_HOLD_RELEASE_NM 90.0
#define CAL_RELAUNCH_BELOW_RPM 950.0
#define CAL_LOCK_MIN_RPM 900.0
#define CAL_RESUME_MIN_RPM 1000.0

/* gear actuators (rails): one-sided position commands, correct on a position frame up to a cycle old */
#define CAL_RAIL_GAIN_PER_MM 0.6
#define CAL_RAIL_ENGAGED_MM 8.5
#define CAL_RAIL_HOLD_BAND_MM 0.4
#define CAL_RAIL_ENGAGED_THRESHOLD_MM 6.0
#define CAL_RAIL_NEUTRAL_MM 1.0
#define CAL_RAIL_NEUTRAL_FAST 0.3
#define CAL_RAIL_NEUTRAL_SLOW_FROM_MM 4.0
#define CAL_RAIL_NEUTRAL_SLOW 0.1
#define CAL_RAIL_NEUTRAL_STOP_MM 0.5

#define CAL_PEDAL_ON 0.02
#define CAL_BRAKE_ON 0.05

/* the gearbox layout as the TCU knows it, for gears 1..7 (index 0: neutral): the rail of each gear (rails 0-1 on
 * the odd shaft and clutch K1, 2-3 on the even shaft and K2) and its direction on that rail */
static const int CAL_RAIL_OF[8] = {-1, 0, 2, 0, 2, 1, 3, 1};
static const double CAL_RAIL_SIGN[8] = {0.0, -1.0, -1.0, 1.0, 1.0, -1.0, -1.0, 1.0};

/* overall ratios (gear x final drive) of gears 1..7 */
static const double CAL_RATIO[8] = {0.0, 15.504, 9.360, 6.305, 4.620, 3.579, 2.894, 2.419};
#define CAL_ENGINE_INERTIA_KG_M2 0.18
#define CAL_RX_RECOVER_S 0.1 /* frames must be fresh this long before an RX fault clears */

#endif
