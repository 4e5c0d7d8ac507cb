/* The TCU's communication layer and tasks: the application behind the vECU HAL (hal/hil_vecu.h).
 *
 * Receive: each frame the TCU consumes is checked for its length, E2E CRC and alive counter (firmware/e2e) and
 * unpacked with the code cantools generates from the DBC; a rejected frame is counted and its last good values
 * are held. A message silent past its RxTimeoutMs is stale: its values fall back to their start values and the
 * controller applies the fail-safe. Send: each task computes the controller (tcu_ctrl.c) and sends its frames at
 * their DBC cycle times, each with its counter and CRC. The E2E data ids and timeouts come from the DBC too
 * (dct_com_cfg.h, generated at build time with dct.h). */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "dct.h"
#include "dct_com_cfg.h"
#include "e2e.h"
#include "hil_vecu.h"
#include "tcu_cal.h"
#include "tcu_com.h"
#include "tcu_ctrl.h"

const uint32_t APP_TASK_PERIOD_US = CAL_TASK_PERIOD_US;

enum { RX_CLUTCH, RX_SPEEDS, RX_ENGINE, RX_DRIVER, RX_VEHICLE, RX_SUPPLY, RX_GEARACT, RX_COUNT };

typedef struct {
    uint32_t id;
    uint8_t length;
    uint32_t timeout_us;
    e2e_checker_t e2e;
    uint64_t last_us;
    int fresh;
} rx_slot_t;

static struct {
    rx_slot_t rx[RX_COUNT];
    tcu_in_t in;
    tcu_out_t out;
    tcu_ctrl_t ctrl;
    uint32_t ticks;
    uint8_t counter[5];
    tcu_com_counters_t n;
} app;

static void rx_slot(int i, uint32_t id, uint8_t length, uint32_t timeout_ms, uint16_t data_id) {
    rx_slot_t *s = &app.rx[i];
    s->id = id;
    s->length = length;
    s->timeout_us = timeout_ms * 1000u;
    e2e_checker_init(&s->e2e, data_id, E2E_DEFAULT_MAX_DELTA);
    s->last_us = 0;
    s->fresh = 0;
}

void app_init(void) {
    memset(&app, 0, sizeof(app));
    rx_slot(RX_CLUTCH, DCT_MECH_CLUTCH_FRAME_ID, DCT_MECH_CLUTCH_LENGTH, DCT_MECH_CLUTCH_RX_TIMEOUT_MS,
            DCT_MECH_CLUTCH_E2E_DATA_ID);
    rx_slot(RX_SPEEDS, DCT_MECH_SPEEDS_FRAME_ID, DCT_MECH_SPEEDS_LENGTH, DCT_MECH_SPEEDS_RX_TIMEOUT_MS,
            DCT_MECH_SPEEDS_E2E_DATA_ID);
    rx_slot(RX_ENGINE, DCT_ECM_ENGINE_FRAME_ID, DCT_ECM_ENGINE_LENGTH, DCT_ECM_ENGINE_RX_TIMEOUT_MS,
            DCT_ECM_ENGINE_E2E_DATA_ID);
    rx_slot(RX_DRIVER, DCT_ECM_DRIVER_FRAME_ID, DCT_ECM_DRIVER_LENGTH, DCT_ECM_DRIVER_RX_TIMEOUT_MS,
            DCT_ECM_DRIVER_E2E_DATA_ID);
    rx_slot(RX_VEHICLE, DCT_ESC_VEHICLE_FRAME_ID, DCT_ESC_VEHICLE_LENGTH, DCT_ESC_VEHICLE_RX_TIMEOUT_MS,
            DCT_ESC_VEHICLE_E2E_DATA_ID);
    rx_slot(RX_SUPPLY, DCT_MECH_SUPPLY_FRAME_ID, DCT_MECH_SUPPLY_LENGTH, DCT_MECH_SUPPLY_RX_TIMEOUT_MS,
            DCT_MECH_SUPPLY_E2E_DATA_ID);
    rx_slot(RX_GEARACT, DCT_MECH_GEAR_ACT_FRAME_ID, DCT_MECH_GEAR_ACT_LENGTH, DCT_MECH_GEAR_ACT_RX_TIMEOUT_MS,
            DCT_MECH_GEAR_ACT_E2E_DATA_ID);
    tcu_ctrl_init(&app.ctrl, CAL_TASK_PERIOD_US / 1e6);
}

/* the decoded values of one accepted frame into the controller's inputs */
static void store(int i, const uint8_t *data, uint8_t dlc) {
    tcu_in_t *in = &app.in;
    switch (i) {
    case RX_CLUTCH: {
        struct dct_mech_clutch_t m;
        dct_mech_clutch_unpack(&m, data, dlc);
        in->p_cyl_bar[0] = dct_mech_clutch_p_cyl1_decode(m.p_cyl1);
        in->p_cyl_bar[1] = dct_mech_clutch_p_cyl2_decode(m.p_cyl2);
        in->s_c_m[0] = dct_mech_clutch_s_c1_decode(m.s_c1);
        in->s_c_m[1] = dct_mech_clutch_s_c2_decode(m.s_c2);
        break;
    }
    case RX_SPEEDS: {
        struct dct_mech_speeds_t m;
        dct_mech_speeds_unpack(&m, data, dlc);
        in->n_shaft_rpm[0] = dct_mech_speeds_n_shaft1_decode(m.n_shaft1);
        in->n_shaft_rpm[1] = dct_mech_speeds_n_shaft2_decode(m.n_shaft2);
        in->n_output_rpm = dct_mech_speeds_n_output_decode(m.n_output);
        break;
    }
    case RX_ENGINE: {
        struct dct_ecm_engine_t m;
        dct_ecm_engine_unpack(&m, data, dlc);
        in->engine_running = m.engine_running != 0;
        in->n_engine_rpm = dct_ecm_engine_n_engine_decode(m.n_engine);
        in->t_engine_nm = dct_ecm_engine_t_engine_decode(m.t_engine);
        in->t_demand_nm = dct_ecm_engine_t_engine_demand_decode(m.t_engine_demand);
        break;
    }
    case RX_DRIVER: {
        struct dct_ecm_driver_t m;
        dct_ecm_driver_unpack(&m, data, dlc);
        in->pedal = dct_ecm_driver_accel_pedal_decode(m.accel_pedal) / 100.0;
        break;
    }
    case RX_VEHICLE: {
        struct dct_esc_vehicle_t m;
        dct_esc_vehicle_unpack(&m, data, dlc);
        in->brake = dct_esc_vehicle_brake_pedal_decode(m.brake_pedal) / 100.0;
        in->v_kmh = dct_esc_vehicle_v_vehicle_decode(m.v_vehicle);
        break;
    }
    case RX_SUPPLY: {
        struct dct_mech_supply_t m;
        dct_mech_supply_unpack(&m, data, dlc);
        in->t_oil_degc = dct_mech_supply_t_oil_decode(m.t_oil);
        break;
    }
    case RX_GEARACT: {
        struct dct_mech_gear_act_t m;
        dct_mech_gear_act_unpack(&m, data, dlc);
        in->x_ga_mm[0] = dct_mech_gear_act_x_ga1_decode(m.x_ga1);
        in->x_ga_mm[1] = dct_mech_gear_act_x_ga2_decode(m.x_ga2);
        in->x_ga_mm[2] = dct_mech_gear_act_x_ga3_decode(m.x_ga3);
        in->x_ga_mm[3] = dct_mech_gear_act_x_ga4_decode(m.x_ga4);
        break;
    }
    default:
        break;
    }
}

/* start values of a stale message's signals (the DBC's: all zero for what the TCU receives) */
static void fall_back(int i) {
    tcu_in_t *in = &app.in;
    switch (i) {
    case RX_CLUTCH:
        in->p_cyl_bar[0] = in->p_cyl_bar[1] = in->s_c_m[0] = in->s_c_m[1] = 0.0;
        break;
    case RX_SPEEDS:
        in->n_shaft_rpm[0] = in->n_shaft_rpm[1] = in->n_output_rpm = 0.0;
        break;
    case RX_ENGINE:
        in->engine_running = 0;
        in->n_engine_rpm = in->t_engine_nm = in->t_demand_nm = 0.0;
        break;
    case RX_DRIVER:
        in->pedal = 0.0;
        break;
    case RX_VEHICLE:
        in->brake = in->v_kmh = 0.0;
        break;
    case RX_SUPPLY:
        in->t_oil_degc = -40.0; /* raw 0 */
        break;
    default:
        in->x_ga_mm[0] = in->x_ga_mm[1] = in->x_ga_mm[2] = in->x_ga_mm[3] = 0.0;
        break;
    }
}

void app_rx(uint32_t id, const uint8_t *data, uint8_t dlc) {
    app.n.rx_frames++;
    for (int i = 0; i < RX_COUNT; i++) {
        rx_slot_t *s = &app.rx[i];
        if (s->id != id) {
            continue;
        }
        if (dlc != s->length) {
            app.n.rej_dlc++;
            return;
        }
        switch (e2e_check(&s->e2e, data, dlc)) {
        case E2E_WRONGCRC:
            app.n.rej_crc++;
            return;
        case E2E_REPEATED:
            app.n.rej_repeated++;
            return;
        case E2E_WRONGSEQUENCE:
            app.n.rej_sequence++;
            return;
        default:
            break;
        }
        store(i, data, dlc);
        s->last_us = vecu_now_us();
        s->fresh = 1;
        return;
    }
    app.n.ignored++; /* not for the TCU (HIL truth, its own frames echoed, another node's) */
}

static void check_timeouts(uint64_t now) {
    int critical_lost = 0, all_fresh = 1;
    for (int i = 0; i < RX_COUNT; i++) {
        rx_slot_t *s = &app.rx[i];
        if (s->fresh && now > s->last_us && now - s->last_us > s->timeout_us) {
            s->fresh = 0;
            app.n.timeouts++;
            e2e_checker_resync(&s->e2e);
            fall_back(i);
        }
        all_fresh = all_fresh && s->fresh;
        if (!s->fresh && (i == RX_CLUTCH || i == RX_SPEEDS || i == RX_ENGINE)) {
            critical_lost = 1;
        }
    }
    app.in.critical_lost = critical_lost;
    app.in.all_fresh = all_fresh;
}

static void send(uint32_t id, uint16_t data_id, uint8_t *buf, int len, int slot) {
    if (len < 2) {
        app.n.tx_errors++;
        return;
    }
    e2e_protect(data_id, buf, (size_t)len, app.counter[slot]);
    app.counter[slot] = (uint8_t)((app.counter[slot] + 1u) % E2E_COUNTER_MODULO);
    if (vecu_send(id, buf, (uint8_t)len) != 0) {
        app.n.tx_errors++;
    } else {
        app.n.tx_frames++;
    }
}

static double clampd(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

static void send_clutch_cmd(const tcu_out_t *o) {
    struct dct_tcu_clutch_cmd_t m;
    uint8_t buf[8];
    dct_tcu_clutch_cmd_init(&m);
    m.s_ccv1 = dct_tcu_clutch_cmd_s_ccv1_encode(clampd(o->s_ccv[0], -1.0, 1.0));
    m.s_ccv2 = dct_tcu_clutch_cmd_s_ccv2_encode(clampd(o->s_ccv[1], -1.0, 1.0));
    send(DCT_TCU_CLUTCH_CMD_FRAME_ID, DCT_TCU_CLUTCH_CMD_E2E_DATA_ID, buf, dct_tcu_clutch_cmd_pack(buf, &m, 8), 0);
}

static void send_gear_cmd(const tcu_out_t *o) {
    struct dct_tcu_gear_cmd_t m;
    uint8_t buf[8];
    dct_tcu_gear_cmd_init(&m);
    m.s_ga1 = dct_tcu_gear_cmd_s_ga1_encode(clampd(o->s_ga[0], -1.0, 1.0));
    m.s_ga2 = dct_tcu_gear_cmd_s_ga2_encode(clampd(o->s_ga[1], -1.0, 1.0));
    m.s_ga3 = dct_tcu_gear_cmd_s_ga3_encode(clampd(o->s_ga[2], -1.0, 1.0));
    m.s_ga4 = dct_tcu_gear_cmd_s_ga4_encode(clampd(o->s_ga[3], -1.0, 1.0));
    send(DCT_TCU_GEAR_CMD_FRAME_ID, DCT_TCU_GEAR_CMD_E2E_DATA_ID, buf, dct_tcu_gear_cmd_pack(buf, &m, 8), 1);
}

static void send_engine_req(const tcu_out_t *o) {
    struct dct_tcu_engine_req_t m;
    uint8_t buf[8];
    dct_tcu_engine_req_init(&m);
    m.trq_interv_req = (uint8_t)(o->trq_interv_req != 0);
    m.hold_req = (uint8_t)(o->hold_req != 0);
    m.trq_limit_req = dct_tcu_engine_req_trq_limit_req_encode(clampd(o->trq_limit_nm, 0.0, 1000.0));
    send(DCT_TCU_ENGINE_REQ_FRAME_ID, DCT_TCU_ENGINE_REQ_E2E_DATA_ID, buf, dct_tcu_engine_req_pack(buf, &m, 8), 2);
}

static void send_status(const tcu_out_t *o) {
    struct dct_tcu_status_t m;
    uint8_t buf[8];
    dct_tcu_status_init(&m);
    m.gear_current = (uint8_t)o->gear_current;
    m.gear_target = (uint8_t)o->gear_target;
    m.phase_k1 = (uint8_t)o->phase_k[0];
    m.phase_k2 = (uint8_t)o->phase_k[1];
    m.shift_phase = (uint8_t)o->shift_phase;
    m.tcu_reaction = 0;
    m.t_c1_target = dct_tcu_status_t_c1_target_encode(clampd(o->t_target_nm[0], 0.0, 1000.0));
    m.t_c2_target = dct_tcu_status_t_c2_target_encode(clampd(o->t_target_nm[1], 0.0, 1000.0));
    m.tcu_fault = (uint8_t)o->tcu_fault;
    send(DCT_TCU_STATUS_FRAME_ID, DCT_TCU_STATUS_E2E_DATA_ID, buf, dct_tcu_status_pack(buf, &m, 8), 3);
}

static void send_valve_cfg(const tcu_out_t *o) {
    struct dct_tcu_valve_cfg_t m;
    uint8_t buf[8];
    dct_tcu_valve_cfg_init(&m);
    m.dither_amp = dct_tcu_valve_cfg_dither_amp_encode(clampd(o->dither_amp, 0.0, 0.2));
    m.dither_freq = dct_tcu_valve_cfg_dither_freq_encode(clampd(o->dither_hz, 0.0, 500.0));
    send(DCT_TCU_VALVE_CFG_FRAME_ID, DCT_TCU_VALVE_CFG_E2E_DATA_ID, buf, dct_tcu_valve_cfg_pack(buf, &m, 8), 4);
}

/* every frame at its DBC cycle time, the slower ones on staggered ticks to spread the bus load */
#define EVERY(cycle_ms) ((cycle_ms) * 1000u / CAL_TASK_PERIOD_US)

void app_tick(void) {
    uint64_t now = vecu_now_us();
    check_timeouts(now);
    tcu_ctrl_step(&app.ctrl, (double)now / 1e6, &app.in, &app.out);
    uint32_t k = app.ticks++;
    send_clutch_cmd(&app.out);
    if (k % EVERY(DCT_TCU_GEAR_CMD_CYCLE_TIME_MS) == 0) {
        send_gear_cmd(&app.out);
    }
    if (k % EVERY(DCT_TCU_ENGINE_REQ_CYCLE_TIME_MS) == 1) {
        send_engine_req(&app.out);
    }
    if (k % EVERY(DCT_TCU_STATUS_CYCLE_TIME_MS) == 2) {
        send_status(&app.out);
    }
    if (k % EVERY(DCT_TCU_VALVE_CFG_CYCLE_TIME_MS) == 3) {
        send_valve_cfg(&app.out);
    }
}

const tcu_com_counters_t *tcu_com_counters(void) { return &app.n; }
