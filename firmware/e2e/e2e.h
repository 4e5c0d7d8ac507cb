/* End-to-end protection of the contract's frames (the same as hil/can/e2e.py): byte 0 is a CRC-8 SAE J1850
 * (poly 0x1D, init 0xFF, final xor 0xFF) over the 16-bit data id (low byte, then high byte) and bytes 1..n-1;
 * the low nibble of byte 1 is a 4-bit alive counter. */
#ifndef HIL_E2E_H
#define HIL_E2E_H

#include <stddef.h>
#include <stdint.h>

#define E2E_COUNTER_MODULO 16u
#define E2E_DEFAULT_MAX_DELTA 2u

typedef enum { E2E_OK = 0, E2E_REPEATED = 1, E2E_WRONGSEQUENCE = 2, E2E_WRONGCRC = 3 } e2e_status_t;

/* The receiver's side of one protected message: the first frame after a resync is taken with any counter. */
typedef struct {
    uint16_t data_id;
    uint8_t max_delta;
    uint8_t last_counter;
    uint8_t has_last;
} e2e_checker_t;

uint8_t e2e_crc8_sae_j1850(const uint8_t *data, size_t len);
uint8_t e2e_crc(uint16_t data_id, const uint8_t *payload, size_t len);
/* Write `counter` into byte 1's low nibble and the CRC into byte 0 (len >= 2). */
void e2e_protect(uint16_t data_id, uint8_t *payload, size_t len, uint8_t counter);
void e2e_checker_init(e2e_checker_t *chk, uint16_t data_id, uint8_t max_delta);
void e2e_checker_resync(e2e_checker_t *chk);
e2e_status_t e2e_check(e2e_checker_t *chk, const uint8_t *payload, size_t len);

#endif
