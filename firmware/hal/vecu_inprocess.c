/* The vECU HAL in-process: the application stepped in virtual time by its host (vecu_abi.h). Frames the
 * application sends wait in a ring until the host takes them. */
#include <stdio.h>
#include <string.h>

#include "hil_vecu.h"
#include "tcu_com.h"
#include "vecu_abi.h"

#define TX_RING 256u

typedef struct {
    uint32_t id;
    uint8_t dlc;
    uint8_t data[VECU_MAX_DLC];
} frame_t;

static struct {
    uint64_t now_us, next_tick_us;
    frame_t tx[TX_RING];
    uint32_t head, count, dropped;
    char stats[512];
} hal;

int vecu_send(uint32_t id, const uint8_t *data, uint8_t dlc) {
    if (hal.count == TX_RING || dlc > VECU_MAX_DLC) {
        hal.dropped++;
        return -1; /* a full queue drops the frame, as a CAN driver's full mailbox does */
    }
    frame_t *f = &hal.tx[(hal.head + hal.count) % TX_RING];
    f->id = id;
    f->dlc = dlc;
    memcpy(f->data, data, dlc);
    hal.count++;
    return 0;
}

uint64_t vecu_now_us(void) { return hal.now_us; }

uint32_t vecu_lib_abi(void) { return VECU_ABI_VERSION; }

uint32_t vecu_lib_task_period_us(void) { return APP_TASK_PERIOD_US; }

void vecu_lib_init(void) {
    memset(&hal, 0, sizeof(hal));
    app_init();
}

void vecu_lib_rx(uint64_t now_us, uint32_t id, const uint8_t *data, uint8_t dlc) {
    if (now_us > hal.now_us) {
        hal.now_us = now_us;
    }
    app_rx(id, data, dlc);
}

void vecu_lib_step(uint64_t now_us) {
    while (hal.next_tick_us <= now_us) {
        hal.now_us = hal.next_tick_us;
        app_tick();
        hal.next_tick_us += APP_TASK_PERIOD_US;
    }
    hal.now_us = now_us;
}

int vecu_lib_tx(uint32_t *id, uint8_t *data, uint8_t *dlc) {
    if (hal.count == 0) {
        return 0;
    }
    frame_t *f = &hal.tx[hal.head];
    *id = f->id;
    *dlc = f->dlc;
    memcpy(data, f->data, f->dlc);
    hal.head = (hal.head + 1u) % TX_RING;
    hal.count--;
    return 1;
}

const char *vecu_lib_stats(void) {
    const tcu_com_counters_t *n = tcu_com_counters();
    snprintf(hal.stats, sizeof(hal.stats),
             "{\"rx_frames\": %u, \"tx_frames\": %u, \"tx_dropped\": %u, \"ignored\": %u, \"rej_dlc\": %u, "
             "\"rej_crc\": %u, \"rej_repeated\": %u, \"rej_sequence\": %u, \"timeouts\": %u}",
             (unsigned)n->rx_frames, (unsigned)n->tx_frames, (unsigned)hal.dropped, (unsigned)n->ignored,
             (unsigned)n->rej_dlc, (unsigned)n->rej_crc, (unsigned)n->rej_repeated, (unsigned)n->rej_sequence,
             (unsigned)n->timeouts);
    return hal.stats;
}
