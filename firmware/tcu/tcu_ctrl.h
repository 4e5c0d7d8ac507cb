/* The TCU's control: launch, shift map, shift sequencing, cascade clutch control and fail-safe, on physical
 * values. Pure: no bus, no clock; tcu_com.c feeds it what it received and sends what it returns. */
#ifndef TCU_CTRL_H
#define TCU_CTRL_H

#include <stdint.h>

enum { GEAR_N = 0, GEAR_MAX = 7 };
/* the DBC's value tables (TCU_Status) */
enum { CLUTCH_OPEN = 0, CLUTCH_PREFILL = 1, CLUTCH_ACTIVE = 2, CLUTCH_EMPTYING = 3 };
enum { SHIFT_NONE = 0, SHIFT_PRESELECT, SHIFT_PREFILL, SHIFT_TORQUE, SHIFT_INERTIA, SHIFT_FINISH, SHIFT_LAUNCH };
enum { FAULT_NONE = 0, FAULT_RX_TIMEOUT = 1, FAULT_RX_E2E = 2 };

typedef struct {
    double p_cyl_bar[2], s_c_m[2];     /* MECH_Clutch */
    double n_shaft_rpm[2], n_output_rpm; /* MECH_Speeds */
    double n_engine_rpm, t_engine_nm, t_demand_nm; /* ECM_Engine */
    int engine_running;
    double pedal, brake; /* 0..1 (ECM_Driver, ESC_Vehicle) */
    double v_kmh;
    double x_ga_mm[4]; /* MECH_GearAct */
    double t_oil_degc; /* MECH_Supply */
    int critical_lost; /* MECH_Clutch, MECH_Speeds or ECM_Engine timed out */
    int all_fresh;     /* every input message received and within its timeout */
} tcu_in_t;

typedef struct {
    double s_ccv[2], s_ga[4];
    int trq_interv_req, hold_req;
    double trq_limit_nm;
    double dither_amp, dither_hz;
    int gear_current, gear_target, phase_k[2], shift_phase, tcu_fault;
    double t_target_nm[2];
} tcu_out_t;

typedef struct {
    double kp, ki, lo, hi, i;
} pi_t;

typedef struct {
    int phase;
    double t_phase;
    pi_t inner, outer;
    double p_fill_bar, fill_timeout_s, oil_degc;
    double s_prev, v, resting;
    int has_prev;
    double target_nm, p_set, command;
} clutch_t;

#define SLIP_AVG_MAX 64

typedef struct {
    double buf[SLIP_AVG_MAX];
    int n, i, count;
    double total;
} moving_avg_t;

typedef struct {
    double h; /* task period, s */
    clutch_t clutch[2];
    moving_avg_t slip_avg[2];
    double sync_time[2];
    int gear, target, preselect[2]; /* gear codes; preselect GEAR_N: none */
    int phase;
    double t_phase, t_gear, t_before, t_preselect;
    int fault, seen_plant, has_fresh;
    double t_fresh;
    int launching, resuming, stopped, closed[2], releasing, off_shaft, shift_up, caught, hill_hold, hold;
    double slip0, slip_integral;
    int has_slip0;
    int interv;
    double interv_limit;
    double targets[2];
} tcu_ctrl_t;

void tcu_ctrl_init(tcu_ctrl_t *c, double period_s);
void tcu_ctrl_step(tcu_ctrl_t *c, double t, const tcu_in_t *in, tcu_out_t *out);
int tcu_shaft_of(int gear);

#endif
