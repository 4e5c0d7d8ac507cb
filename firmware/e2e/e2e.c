/* End-to-end protection: see e2e.h. Table-free (8 shifts a byte): the frames are at most 8 bytes. */
#include "e2e.h"

#define CRC_POLY 0x1Du
#define CRC_INIT 0xFFu
#define CRC_XOR 0xFFu

static uint8_t crc_byte(uint8_t crc, uint8_t byte) {
    crc ^= byte;
    for (int i = 0; i < 8; i++) {
        crc = (uint8_t)((crc & 0x80u) ? (uint8_t)((crc << 1) ^ CRC_POLY) : (uint8_t)(crc << 1));
    }
    return crc;
}

uint8_t e2e_crc8_sae_j1850(const uint8_t *data, size_t len) {
    uint8_t crc = CRC_INIT;
    for (size_t i = 0; i < len; i++) {
        crc = crc_byte(crc, data[i]);
    }
    return (uint8_t)(crc ^ CRC_XOR);
}

uint8_t e2e_crc(uint16_t data_id, const uint8_t *payload, size_t len) {
    uint8_t crc = crc_byte(CRC_INIT, (uint8_t)(data_id & 0xFFu));
    crc = crc_byte(crc, (uint8_t)(data_id >> 8));
    for (size_t i = 1; i < len; i++) {
        crc = crc_byte(crc, payload[i]);
    }
    return (uint8_t)(crc ^ CRC_XOR);
}

void e2e_protect(uint16_t data_id, uint8_t *payload, size_t len, uint8_t counter) {
    if (len < 2) {
        return;
    }
    payload[1] = (uint8_t)((payload[1] & 0xF0u) | (counter & 0x0Fu));
    payload[0] = e2e_crc(data_id, payload, len);
}

void e2e_checker_init(e2e_checker_t *chk, uint16_t data_id, uint8_t max_delta) {
    chk->data_id = data_id;
    chk->max_delta = max_delta;
    chk->last_counter = 0;
    chk->has_last = 0;
}

void e2e_checker_resync(e2e_checker_t *chk) { chk->has_last = 0; }

e2e_status_t e2e_check(e2e_checker_t *chk, const uint8_t *payload, size_t len) {
    if (len < 2 || e2e_crc(chk->data_id, payload, len) != payload[0]) {
        return E2E_WRONGCRC;
    }
    uint8_t counter = (uint8_t)(payload[1] & 0x0Fu);
    uint8_t had = chk->has_last;
    uint8_t last = chk->last_counter;
    chk->last_counter = counter;
    chk->has_last = 1;
    if (!had) {
        return E2E_OK;
    }
    uint8_t delta = (uint8_t)((counter + E2E_COUNTER_MODULO - last) % E2E_COUNTER_MODULO);
    if (delta == 0) {
        return E2E_REPEATED;
    }
    return delta > chk->max_delta ? E2E_WRONGSEQUENCE : E2E_OK;
}
