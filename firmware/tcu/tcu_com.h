/* What the TCU's communication layer counts: frames, rejections by kind, timeouts (reported by each HAL). */
#ifndef TCU_COM_H
#define TCU_COM_H

#include <stdint.h>

typedef struct {
    uint32_t rx_frames, tx_frames, tx_errors, ignored;
    uint32_t rej_dlc, rej_crc, rej_repeated, rej_sequence;
    uint32_t timeouts;
} tcu_com_counters_t;

const tcu_com_counters_t *tcu_com_counters(void);

#endif
