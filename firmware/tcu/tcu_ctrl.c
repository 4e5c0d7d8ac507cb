/* The TCU's control (see tcu_ctrl.h): a shift is PRESELECT -> PREFILL -> TORQUE <-> INERTIA -> FINISH; a launch
 * slips the 1st-gear clutch at a pedal-dependent engine speed; a lost plant frame drains both clutches. Each clutch
 * runs a cascade: outer PI on plate position (target capacity through the characteristic) -> pressure set point,
 * inner PI on p_Cyl -> valve command, with a pre-fill to the touch point and an anti-windup reset after emptying. */
#include "tcu_ctrl.h"

#include <math.h>
#include <stddef.h>

#include "tcu_cal.h"

#define RAD_S_PER_RPM (3.14159265358979323846 / 30.0)
#define NO_TORQUE_LIMIT_NM 1000.0

static double clampd(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }
static double maxd(double a, double b) { return a > b ? a : b; }
static double mind(double a, double b) { return a < b ? a : b; }

/* a table held constant outside its ends, linear between points */
static double interp(double x, const double *xs, const double *ys, int n) {
    if (x <= xs[0]) {
        return ys[0];
    }
    if (x >= xs[n - 1]) {
        return ys[n - 1];
    }
    int i = 1;
    while (xs[i] <= x) {
        i++;
    }
    return ys[i - 1] + (ys[i] - ys[i - 1]) * (x - xs[i - 1]) / (xs[i] - xs[i - 1]);
}

static double capacity_at(double s_m) { return interp(s_m, CAL_CHAR_S_M, CAL_CHAR_T_NM, CAL_CHAR_POINTS); }
static double position_for(double nm) { return interp(nm, CAL_CHAR_T_NM, CAL_CHAR_S_M, CAL_CHAR_POINTS); }

/* the shaft (0: odd, K1; 1: even, K2) of a gear, from the layout in the calibration */
int tcu_shaft_of(int gear) { return CAL_RAIL_OF[gear] >= 2 ? 1 : 0; }


static double engine_rpm_in(int gear, double n_out) { return CAL_RATIO[gear] * n_out; }

/* -- PI with output limits and conditional integration (no integration into saturation) ------------------ */
static void pi_init(pi_t *p, double kp, double ki, double lo, double hi) {
    p->kp = kp;
    p->ki = ki;
    p->lo = lo;
    p->hi = hi;
    p->i = 0.0;
}

static double pi_update(pi_t *p, double err, double h) {
    double u = p->kp * err + p->i;
    if ((p->lo < u && u < p->hi) || (u >= p->hi && err < 0) || (u <= p->lo && err > 0)) {
        p->i += p->ki * err * h;
    }
    return clampd(p->kp * err + p->i, p->lo, p->hi);
}

/* -- one clutch ------------------------------------------------------------------------------------------ */
static void clutch_init(clutch_t *c) {
    pi_init(&c->inner, CAL_INNER_KP_PER_BAR, CAL_INNER_KI_PER_BAR_S, -1.0, 1.0);
    pi_init(&c->outer, CAL_OUTER_KP_BAR_PER_M, CAL_OUTER_KP_BAR_PER_M / CAL_OUTER_TI_S, 0.0, CAL_OUTER_MAX_BAR);
    c->phase = CLUTCH_OPEN;
    c->t_phase = 0.0;
    c->p_fill_bar = CAL_FILL_BAR;
    c->fill_timeout_s = CAL_FILL_TIMEOUT_S;
    c->oil_degc = NAN;
    c->has_prev = 0;
    c->s_prev = c->v = c->resting = 0.0;
    c->target_nm = c->p_set = c->command = 0.0;
}

static void clutch_enter(clutch_t *c, int phase, double t) {
    c->phase = phase;
    c->t_phase = t;
}

static void clutch_set_oil(clutch_t *c, double degc) {
    if (degc == c->oil_degc) {
        return;
    }
    c->oil_degc = degc;
    c->p_fill_bar = CAL_FILL_BAR * interp(degc, CAL_OIL_DEGC, CAL_FILL_BAR_FACTOR, CAL_OIL_POINTS);
    c->fill_timeout_s = CAL_FILL_TIMEOUT_S * interp(degc, CAL_OIL_DEGC, CAL_FILL_TIMEOUT_FACTOR, CAL_OIL_POINTS);
}

static void clutch_prefill(clutch_t *c, double t) {
    if (c->phase == CLUTCH_OPEN || c->phase == CLUTCH_EMPTYING) {
        c->inner.i = 0.0;
        c->resting = 0.0;
        clutch_enter(c, CLUTCH_PREFILL, t);
    }
}

static void clutch_open(clutch_t *c, double t) {
    if (c->phase == CLUTCH_PREFILL || c->phase == CLUTCH_ACTIVE) {
        clutch_enter(c, CLUTCH_EMPTYING, t);
    }
}

static void clutch_force_open(clutch_t *c, double t) {
    c->inner.i = 0.0;
    c->outer.i = 0.0;
    c->target_nm = 0.0;
    clutch_enter(c, CLUTCH_OPEN, t);
}

static int clutch_ready(const clutch_t *c) { return c->phase == CLUTCH_ACTIVE; }

/* one control step: S_CCV in -1..1 */
static double clutch_update(clutch_t *c, double t, double h, double target_nm, double p_bar, double s_m) {
    c->target_nm = maxd(0.0, target_nm);
    if (c->has_prev) {
        c->v += ((s_m - c->s_prev) / h - c->v) * h / (0.004 + h); /* the position comes every 2 ms */
    }
    c->s_prev = s_m;
    c->has_prev = 1;
    if (c->phase == CLUTCH_PREFILL) {
        const double p_hold = CAL_TOUCH_PRESSURE_BAR + CAL_FILL_HOLD_MARGIN_BAR;
        int holding = s_m >= CAL_TOUCH_POINT_M - CAL_FILL_FAST_MARGIN_M;
        c->p_set = holding ? p_hold : c->p_fill_bar;
        int at_rest = holding && fabs(c->v) < CAL_FILL_REST_SPEED_M_S && p_bar >= p_hold - CAL_FILL_REST_TOL_BAR;
        c->resting = at_rest ? c->resting + h : 0.0;
        if (c->resting >= CAL_FILL_REST_TIME_S || t - c->t_phase > c->fill_timeout_s) {
            c->outer.i = maxd(p_bar, CAL_TOUCH_PRESSURE_BAR); /* bumpless: from the last pre-fill pressure */
            clutch_enter(c, CLUTCH_ACTIVE, t);
        }
    }
    if (c->phase == CLUTCH_ACTIVE) {
        c->p_set = pi_update(&c->outer, position_for(c->target_nm) - s_m, h);
    } else if (c->phase == CLUTCH_EMPTYING) {
        c->p_set = 0.0;
        if (p_bar < CAL_EMPTY_DONE_BAR || t - c->t_phase > CAL_EMPTY_TIMEOUT_S) {
            c->inner.i = 0.0; /* anti-windup: the command back to about zero at once */
            clutch_enter(c, CLUTCH_OPEN, t);
        }
    }
    if (c->phase == CLUTCH_OPEN) {
        c->p_set = 0.0;
        c->command = 0.0;
        return 0.0;
    }
    /* condition-based gain: soft volume while filling or emptying, stiff once clamped */
    c->inner.kp = c->phase == CLUTCH_ACTIVE ? CAL_INNER_KP_PER_BAR : CAL_INNER_FILL_KP_PER_BAR;
    c->command = pi_update(&c->inner, c->p_set - p_bar, h);
    return c->command;
}

/* -- slip averaged over the flywheel's ringing ------------------------------------------------------------ */
static void avg_init(moving_avg_t *a, int n) {
    a->n = n < 1 ? 1 : (n > SLIP_AVG_MAX ? SLIP_AVG_MAX : n);
    a->i = a->count = 0;
    a->total = 0.0;
    for (int k = 0; k < SLIP_AVG_MAX; k++) {
        a->buf[k] = 0.0;
    }
}

static double avg_add(moving_avg_t *a, double x) {
    a->total += x - a->buf[a->i];
    a->buf[a->i] = x;
    a->i = (a->i + 1) % a->n;
    if (a->count < a->n) {
        a->count++;
    }
    return a->total / a->count;
}

/* -- the shift map: up and down lines over pedal, one gear at a time, a minimum time in gear -------------- */
static int desired_gear(int gear, double n_out, double pedal, double time_in_gear) {
    if (time_in_gear < CAL_MIN_GEAR_TIME_S) {
        return gear;
    }
    double rpm = engine_rpm_in(gear, n_out);
    if (gear < GEAR_MAX && rpm > CAL_UP_RPM_BASE + CAL_UP_RPM_SLOPE * pedal &&
        engine_rpm_in(gear + 1, n_out) > CAL_DOWN_RPM_BASE + CAL_DOWN_RPM_SLOPE * pedal + CAL_UP_MARGIN_RPM) {
        return gear + 1;
    }
    if (gear > 1 && rpm < CAL_DOWN_RPM_BASE + CAL_DOWN_RPM_SLOPE * pedal) {
        return gear - 1;
    }
    return gear;
}

/* -- the controller ---------------------------------------------------------------------------------------- */
void tcu_ctrl_init(tcu_ctrl_t *c, double period_s) {
    c->h = period_s;
    for (int i = 0; i < 2; i++) {
        clutch_init(&c->clutch[i]);
        avg_init(&c->slip_avg[i], (int)lround(CAL_SYNC_WINDOW_S / period_s));
        c->sync_time[i] = 0.0;
        c->closed[i] = 0;
        c->targets[i] = 0.0;
    }
    c->gear = c->target = 1;
    c->preselect[0] = 1;
    c->preselect[1] = 2;
    c->phase = SHIFT_NONE;
    c->t_phase = c->t_gear = c->t_before = 0.0;
    c->t_preselect = -INFINITY;
    c->fault = FAULT_NONE;
    c->seen_plant = c->has_fresh = 0;
    c->t_fresh = 0.0;
    c->launching = c->resuming = 0;
    c->stopped = 1;
    c->releasing = GEAR_N;
    c->off_shaft = 0;
    c->shift_up = 1;
    c->caught = c->hill_hold = c->hold = 0;
    c->slip0 = c->slip_integral = 0.0;
    c->has_slip0 = 0;
    c->interv = 0;
    c->interv_limit = NO_TORQUE_LIMIT_NM;
}

static void enter(tcu_ctrl_t *c, int phase, double t) {
    c->phase = phase;
    c->t_phase = t;
}

static int engaged(const tcu_in_t *in, int gear) {
    return CAL_RAIL_SIGN[gear] * in->x_ga_mm[CAL_RAIL_OF[gear]] >= CAL_RAIL_ENGAGED_THRESHOLD_MM;
}

static double closed_target(double t_in) { return CAL_CLOSED_MARGIN * maxd(t_in, 0.0) + CAL_CLOSED_OFFSET_NM; }

/* clutch torque beyond the engine's that brings the slip to zero in the target inertia-phase time */
static double sync_boost(double slip_rpm) {
    return CAL_ENGINE_INERTIA_KG_M2 * fabs(slip_rpm) * RAD_S_PER_RPM / CAL_INERTIA_TARGET_S;
}

static void open_both(tcu_ctrl_t *c, double t, int force) {
    if (!force && c->closed[tcu_shaft_of(c->gear)]) {
        c->releasing = c->gear; /* GearCurrent says it until its clutch has emptied */
    }
    for (int i = 0; i < 2; i++) {
        if (force) {
            clutch_force_open(&c->clutch[i], t);
        } else {
            clutch_open(&c->clutch[i], t);
        }
        c->closed[i] = 0;
    }
    c->launching = c->resuming = 0;
    c->phase = SHIFT_NONE;
}

static void to_standstill(tcu_ctrl_t *c) {
    c->gear = c->target = 1;
    c->preselect[0] = 1;
    c->preselect[1] = 2;
    c->stopped = 1;
    c->hill_hold = 0;
}

static void lock_clutch(tcu_ctrl_t *c, int shaft, double t_in) {
    c->launching = c->resuming = 0;
    c->hill_hold = 0;
    c->closed[shaft] = 1;
    c->phase = SHIFT_NONE;
    c->t_gear = 0.0;
    c->targets[shaft] = closed_target(t_in);
}

/* the gear the shift map holds at this speed, walked from `gear`; GEAR_N when even that would lug the engine */
static int resume_gear(int gear, double n_out, double pedal) {
    for (int k = 0; k < GEAR_MAX; k++) {
        int next = desired_gear(gear, n_out, pedal, INFINITY);
        if (next == gear) {
            break;
        }
        gear = next;
    }
    return engine_rpm_in(gear, n_out) >= CAL_RESUME_MIN_RPM ? gear : GEAR_N;
}

/* after a fault, or at power-up: launch again at standstill, else re-engage the gear for this speed */
static void restart(tcu_ctrl_t *c, double t, const tcu_in_t *in) {
    open_both(c, t, 1);
    c->t_gear = 0.0;
    int g = resume_gear(c->gear, in->n_output_rpm, in->pedal);
    c->gear = c->target = g != GEAR_N ? g : 1;
    c->stopped = g == GEAR_N;
    c->resuming = g != GEAR_N;
    if (g != GEAR_N) {
        c->preselect[tcu_shaft_of(g)] = g;
    }
}

static void begin_shift(tcu_ctrl_t *c, double t, int want, int off_shaft, double t_in) {
    c->target = want;
    c->preselect[tcu_shaft_of(want)] = want;
    c->t_before = maxd(t_in, 0.0);
    c->off_shaft = off_shaft;
    c->has_slip0 = 0;
    c->shift_up = want > c->gear;
    enter(c, SHIFT_PRESELECT, t);
}

static void launch(tcu_ctrl_t *c, double t, const tcu_in_t *in) {
    const int g = 1, a = 0;
    c->gear = c->target = g;
    if (!engaged(in, g)) {
        c->preselect[a] = g;
        return;
    }
    c->stopped = 0;
    c->launching = 1;
    c->phase = SHIFT_LAUNCH;
    clutch_t *k = &c->clutch[a];
    if (k->phase == CLUTCH_OPEN || k->phase == CLUTCH_EMPTYING) {
        clutch_prefill(k, t);
    }
    double n_target = CAL_LAUNCH_RPM_BASE + CAL_LAUNCH_RPM_SLOPE * in->pedal;
    /* hill-start assist: rolling back, ask the ESC to hold until the clutch can hold the car (latched) */
    if (in->v_kmh < -CAL_ROLLBACK_KMH) {
        c->hill_hold = 1;
    } else if (c->hill_hold && capacity_at(in->s_c_m[a]) >= CAL_HOLD_RELEASE_NM) {
        c->hill_hold = 0;
    }
    c->hold = c->hill_hold;
    if (in->pedal < CAL_PEDAL_ON) {
        c->targets[a] = CAL_CREEP_NM;
    } else {
        c->targets[a] = maxd(0.0, in->t_demand_nm + CAL_LAUNCH_GAIN_NM_PER_RPM * (in->n_engine_rpm - n_target));
    }
    double slip = in->n_engine_rpm - in->n_shaft_rpm[a];
    if (fabs(slip) < CAL_LOCK_RPM && in->n_engine_rpm > CAL_LOCK_MIN_RPM && clutch_ready(k)) {
        lock_clutch(c, a, in->t_engine_nm);
    }
}

/* re-engage the gear at speed: its clutch closes with slip control and locks once the slip is gone */
static void resume(tcu_ctrl_t *c, double t, const tcu_in_t *in) {
    int g = c->gear, a = tcu_shaft_of(g);
    c->phase = SHIFT_LAUNCH;
    if (!engaged(in, g)) {
        c->interv = 1; /* clutch open, gear not in yet: the engine must not flare meanwhile */
        c->interv_limit = 0.0;
        return;
    }
    clutch_t *k = &c->clutch[a];
    if (k->phase == CLUTCH_OPEN || k->phase == CLUTCH_EMPTYING) {
        clutch_prefill(k, t);
    }
    double slip = in->n_engine_rpm - in->n_shaft_rpm[a];
    c->targets[a] = maxd(in->t_demand_nm, 0.0) + CAL_LAUNCH_GAIN_NM_PER_RPM * fabs(slip);
    if (fabs(slip) < CAL_LOCK_RPM && clutch_ready(k)) {
        lock_clutch(c, a, in->t_engine_nm);
    }
}

static void drive(tcu_ctrl_t *c, double t, const tcu_in_t *in) {
    int g = c->gear, a = tcu_shaft_of(g), b = 1 - a;
    int pedal_on = in->pedal > CAL_PEDAL_ON;
    if (c->phase == SHIFT_NONE && c->closed[a]) {
        /* preselect the likely next gear on the idle shaft, held a while against a flickering pedal */
        int next = pedal_on ? (g < GEAR_MAX ? g + 1 : g) : (g > 1 ? g - 1 : g);
        if (tcu_shaft_of(next) == b && next != c->preselect[b] && t - c->t_preselect >= CAL_PRESELECT_HOLD_S) {
            c->preselect[b] = next;
            c->t_preselect = t;
        }
    }
    if (in->v_kmh < CAL_OPEN_BELOW_KMH && in->brake > CAL_BRAKE_ON && !pedal_on) {
        open_both(c, t, 0); /* stop: clutches open, 1st and 2nd preselected */
        to_standstill(c);
        return;
    }
    if (c->resuming) {
        resume(c, t, in);
        return;
    }
    if (c->stopped || c->launching) {
        launch(c, t, in);
        return;
    }
    if (in->n_engine_rpm < CAL_RELAUNCH_BELOW_RPM && g == 1) {
        c->launching = 1;
        c->closed[a] = 0;
        launch(c, t, in);
        return;
    }
    c->targets[a] = closed_target(in->t_engine_nm);
    if (c->clutch[a].phase != CLUTCH_ACTIVE) {
        clutch_prefill(&c->clutch[a], t);
    }
    c->t_gear += c->h;
    int want = desired_gear(g, in->n_output_rpm, in->pedal, c->t_gear);
    if (engine_rpm_in(g, in->n_output_rpm) < CAL_LUG_DOWN_BELOW_RPM && g > 1) {
        want = g - 1; /* lugging, judged from the output speed (the crank's own speed rings) */
    }
    if (want != g) {
        begin_shift(c, t, want, a, in->t_engine_nm);
    }
}

static int power_on(const tcu_ctrl_t *c) { return c->t_before > CAL_POWER_ON_ABOVE_NM; }
static double reference_torque(const tcu_ctrl_t *c) { return maxd(c->t_before, CAL_MIN_REFERENCE_NM); }
static int synchronised(const tcu_ctrl_t *c, int shaft) { return c->sync_time[shaft] >= CAL_SYNC_HOLD_S; }

/* in the sync band, the on-coming clutch is clamped as FINISH will clamp it, so the engine cannot slip again */
static void clamp_near_sync(tcu_ctrl_t *c, int b, const tcu_in_t *in) {
    if (c->sync_time[b] > 0.0) {
        c->targets[b] = maxd(c->targets[b], closed_target(maxd(in->t_engine_nm, c->t_before)));
    }
}

static void finish(tcu_ctrl_t *c, double t) {
    int b = tcu_shaft_of(c->target);
    c->closed[0] = c->closed[1] = 0;
    c->closed[b] = 1;
    c->gear = c->target;
    c->t_gear = 0.0;
    enter(c, SHIFT_FINISH, t);
}

static void after_prefill(tcu_ctrl_t *c, double t, int a, int b) {
    if (!clutch_ready(&c->clutch[b])) {
        return;
    }
    /* up-shifts and power-on down-shifts hand over torque first; a coast down-shift synchronises first */
    enter(c, (c->shift_up || !power_on(c)) ? SHIFT_TORQUE : SHIFT_INERTIA, t);
    if (!c->shift_up && !power_on(c)) {
        clutch_open(&c->clutch[a], t);
    }
}

static void torque_phase(tcu_ctrl_t *c, double t, const tcu_in_t *in, int a, int b, double t_hold) {
    double alpha = mind(1.0, (t - c->t_phase) / CAL_TORQUE_PHASE_S);
    double t_ref = reference_torque(c);
    if (c->shift_up) {
        c->targets[b] = alpha * t_ref * CAL_HANDOVER_LEAD;
        c->targets[a] = (1.0 - alpha) * t_hold;
        /* hand over once the on-coming clutch carries the torque (capacity from its position), not by time */
        double carried = capacity_at(in->s_c_m[b]);
        int late = t - c->t_phase > CAL_TORQUE_PHASE_S + CAL_HANDOVER_WAIT_S;
        if (alpha >= 1.0 && (carried >= CAL_HANDOVER_FRACTION * t_ref || late)) {
            clutch_open(&c->clutch[a], t);
            enter(c, SHIFT_INERTIA, t);
        }
        return;
    }
    if (power_on(c)) { /* hand over the torque the engine gives now (the driver may have pressed on) */
        t_ref = maxd(t_ref, in->t_engine_nm);
        t_hold = maxd(t_hold, closed_target(in->t_engine_nm));
    }
    c->targets[b] = alpha * t_hold + (1.0 - alpha) * t_ref;
    c->targets[a] = (1.0 - alpha) * t_ref;
    if (alpha >= 1.0) {
        clutch_open(&c->clutch[a], t);
        if (synchronised(c, b)) {
            finish(c, t);
        } else { /* handed over, not synchronised (a coast down-shift): pull the engine to the shaft */
            double slip = in->n_engine_rpm - in->n_shaft_rpm[b];
            c->targets[b] = maxd(c->targets[b], fabs(in->t_engine_nm) + sync_boost(slip));
            clamp_near_sync(c, b, in);
        }
    }
}

static void inertia_phase(tcu_ctrl_t *c, double t, const tcu_in_t *in, int a, int b) {
    double slip = in->n_engine_rpm - in->n_shaft_rpm[b];
    double boost = sync_boost(slip);
    double t_ref = maxd(reference_torque(c), fabs(in->t_engine_nm));
    if (c->shift_up) {
        if (!c->has_slip0) {
            c->slip0 = maxd(slip, 1.0);
            c->has_slip0 = 1;
            c->slip_integral = 0.0;
            c->caught = 0;
        }
        c->caught = c->caught || slip <= CAL_SYNC_RPM;
        c->slip_integral += fabs(slip) * c->h; /* a clutch that carries less than believed is asked for more */
        /* soft landing: the engine gets its torque back as the slip closes; the clutch takes a reserve */
        double land = clampd(1.0 - slip / (CAL_LANDING_FRACTION * c->slip0), 0.0, 1.0);
        double reserve = land * CAL_LANDING_RESERVE * t_ref;
        c->targets[b] = t_ref + boost + reserve + CAL_INERTIA_INTEGRAL_NM_PER_RPM_S * c->slip_integral;
        c->interv = 1;
        c->interv_limit = (CAL_INTERVENTION_FRACTION + (1.0 - CAL_INTERVENTION_FRACTION) * land) * t_ref;
        clamp_near_sync(c, b, in);
        if (synchronised(c, b)) {
            finish(c, t);
        }
    } else if (power_on(c)) {
        c->targets[a] = CAL_FLARE_HOLD_FRACTION * t_ref; /* let the engine flare to the lower gear's speed */
        c->targets[b] = 0.0;
        if (slip > -CAL_SYNC_RPM) {
            enter(c, SHIFT_TORQUE, t);
        }
    } else {
        c->targets[b] = fabs(in->t_engine_nm) + boost;
        clamp_near_sync(c, b, in);
        if (synchronised(c, b)) {
            finish(c, t);
        }
    }
}

static void shift(tcu_ctrl_t *c, double t, const tcu_in_t *in) {
    int a = c->off_shaft, b = tcu_shaft_of(c->target);
    double t_hold = closed_target(c->t_before);
    if (c->phase == SHIFT_PRESELECT) {
        c->targets[a] = t_hold;
        if (engaged(in, c->target)) {
            clutch_prefill(&c->clutch[b], t);
            enter(c, SHIFT_PREFILL, t);
        }
    }
    if (c->phase == SHIFT_PREFILL) {
        c->targets[a] = t_hold;
        after_prefill(c, t, a, b);
    }
    if (c->phase == SHIFT_TORQUE) {
        torque_phase(c, t, in, a, b, t_hold);
    }
    if (c->phase == SHIFT_INERTIA) {
        inertia_phase(c, t, in, a, b);
    }
    if (c->phase == SHIFT_FINISH) {
        c->targets[b] = closed_target(maxd(in->t_engine_nm, c->t_before));
        if (c->clutch[a].phase == CLUTCH_OPEN && t - c->t_phase >= CAL_FINISH_HOLD_S) {
            c->preselect[a] = GEAR_N; /* held at least two status cycles, so every trace shows FINISH */
            c->phase = SHIFT_NONE;
        }
    }
}

/* one rail's valve command, one-sided: into a gear only towards its end stop, to neutral only towards the
 * centre and slowly near it, so that a position frame up to a cycle old never makes it hunt */
static double rail_command(double want_mm, double x_mm) {
    if (want_mm != 0.0) {
        double sign = want_mm > 0.0 ? 1.0 : -1.0;
        double left = sign * (want_mm - x_mm);
        if (left <= CAL_RAIL_HOLD_BAND_MM) {
            return 0.0;
        }
        return sign * mind(1.0, CAL_RAIL_GAIN_PER_MM * left);
    }
    double d = fabs(x_mm);
    if (d <= CAL_RAIL_NEUTRAL_STOP_MM) {
        return 0.0;
    }
    double u = d > CAL_RAIL_NEUTRAL_SLOW_FROM_MM ? CAL_RAIL_NEUTRAL_FAST : CAL_RAIL_NEUTRAL_SLOW;
    return x_mm > 0.0 ? -u : u;
}

static void rail_commands(const tcu_ctrl_t *c, const tcu_in_t *in, double *s_ga) {
    double want[4] = {0.0, 0.0, 0.0, 0.0};
    for (int shaft = 0; shaft < 2; shaft++) {
        int g = c->preselect[shaft];
        if (g == GEAR_N) {
            continue;
        }
        int rail = CAL_RAIL_OF[g];
        if (fabs(in->x_ga_mm[rail ^ 1]) > CAL_RAIL_NEUTRAL_MM) {
            continue; /* interlock: the other rail of this shaft to neutral first */
        }
        want[rail] = CAL_RAIL_SIGN[g] * CAL_RAIL_ENGAGED_MM;
    }
    for (int i = 0; i < 4; i++) {
        s_ga[i] = rail_command(want[i], in->x_ga_mm[i]);
    }
}

static int gear_current(tcu_ctrl_t *c) {
    if (c->closed[tcu_shaft_of(c->gear)]) {
        return c->gear;
    }
    if (c->releasing != GEAR_N && c->clutch[tcu_shaft_of(c->releasing)].phase == CLUTCH_EMPTYING) {
        return c->releasing; /* a stop opens it: the plant drives through it until it has emptied */
    }
    c->releasing = GEAR_N;
    return GEAR_N;
}

static void outputs(tcu_ctrl_t *c, const double *cmds, const double *s_ga, tcu_out_t *out) {
    for (int i = 0; i < 2; i++) {
        out->s_ccv[i] = cmds[i];
        out->phase_k[i] = c->clutch[i].phase;
        out->t_target_nm[i] = mind(c->clutch[i].target_nm, 1000.0);
    }
    for (int i = 0; i < 4; i++) {
        out->s_ga[i] = s_ga[i];
    }
    out->trq_interv_req = c->interv;
    out->trq_limit_nm = clampd(c->interv_limit, 0.0, NO_TORQUE_LIMIT_NM);
    out->hold_req = c->hold;
    out->dither_amp = c->fault == FAULT_NONE ? CAL_DITHER_AMP : 0.0;
    out->dither_hz = CAL_DITHER_HZ;
    out->gear_current = gear_current(c);
    out->gear_target = c->target;
    out->shift_phase = c->phase;
    out->tcu_fault = c->fault;
}

/* the documented fail-safe: both clutches drained at once, rails held, the engine held at its speed */
static void safe_outputs(tcu_ctrl_t *c, double t, tcu_out_t *out) {
    static const double drain[2] = {-1.0, -1.0}, hold_rails[4] = {0.0, 0.0, 0.0, 0.0};
    open_both(c, t, 1);
    c->interv = 1;
    c->interv_limit = 0.0;
    c->hold = 0;
    outputs(c, drain, hold_rails, out);
}

static void observe(tcu_ctrl_t *c, const tcu_in_t *in) {
    for (int i = 0; i < 2; i++) {
        clutch_set_oil(&c->clutch[i], in->t_oil_degc);
        double near = fabs(avg_add(&c->slip_avg[i], in->n_engine_rpm - in->n_shaft_rpm[i])) < CAL_SYNC_RPM;
        c->sync_time[i] = near ? c->sync_time[i] + c->h : 0.0;
    }
}

void tcu_ctrl_step(tcu_ctrl_t *c, double t, const tcu_in_t *in, tcu_out_t *out) {
    if (in->critical_lost) {
        if (c->seen_plant) {
            c->fault = FAULT_RX_TIMEOUT;
        }
        c->has_fresh = 0;
        safe_outputs(c, t, out);
        return;
    }
    if (!c->seen_plant) {
        if (!in->all_fresh) { /* (re)started: the restart decides from every input, so all of them first */
            safe_outputs(c, t, out);
            return;
        }
        c->seen_plant = 1;
        restart(c, t, in);
    }
    if (c->fault != FAULT_NONE) {
        if (!c->has_fresh) {
            c->has_fresh = 1;
            c->t_fresh = t;
        }
        if (t - c->t_fresh < CAL_RX_RECOVER_S) {
            safe_outputs(c, t, out);
            return;
        }
        c->fault = FAULT_NONE; /* the plant is back: restart from its actual state */
        restart(c, t, in);
    }
    observe(c, in);
    c->hold = 0;
    c->targets[0] = c->targets[1] = 0.0;
    c->interv = 0;
    c->interv_limit = NO_TORQUE_LIMIT_NM;
    if (!in->engine_running) {
        open_both(c, t, 0);
    } else if (c->phase == SHIFT_NONE || c->phase == SHIFT_LAUNCH) {
        drive(c, t, in);
    } else if (in->n_engine_rpm < CAL_RELAUNCH_BELOW_RPM) {
        open_both(c, t, 0); /* pulled down mid-shift (braking to a stop): abort, drive off again as a launch */
        to_standstill(c);
    } else {
        shift(c, t, in);
    }
    double cmds[2], s_ga[4];
    for (int i = 0; i < 2; i++) {
        cmds[i] = clutch_update(&c->clutch[i], t, c->h, c->targets[i], in->p_cyl_bar[i], in->s_c_m[i]);
    }
    rail_commands(c, in, s_ga);
    outputs(c, cmds, s_ga, out);
}
