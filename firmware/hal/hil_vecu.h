/* The vECU HAL: everything the TCU application knows of the machine it runs on.
 *
 * The application is the same object code on a bench, in CI and on a laptop; only the implementation of these
 * four calls changes (as Vector's vVIRTUALtarget swaps only the MCAL CAN driver):
 *   hal/vecu_socketcan.c  a raw CAN_RAW socket; free-running on CLOCK_MONOTONIC (clock_nanosleep on absolute
 *                         deadlines), or in synchronised time (--sync: the plant's HIL_SyncStep/HIL_SyncAck
 *                         protocol, one task tick per plant step that falls on the task period);
 *   hal/vecu_inprocess.c  a shared library stepped by the Python runtime in virtual time, exchanging raw frames
 *                         with its in-process bus (the C ABI in vecu_abi.h).
 *
 * Direction HAL -> application (the application defines these):
 *   app_init()      once, before any frame or tick;
 *   app_rx(...)     each frame received from the bus, in bus order, before the tick that is to read it;
 *   app_tick()      every APP_TASK_PERIOD_US of HAL time: the application's cyclic task (it reads what app_rx
 *                   stored, computes and sends);
 * Direction application -> HAL (the HAL defines these):
 *   vecu_send(...)  queue one classic CAN frame for the bus; 0 on success, -1 if it could not be sent;
 *   vecu_now_us()   the HAL's time in microseconds: wall time since start when free-running, the plant's step
 *                   time in synchronised and in-process time. Monotonic, never wall-clock (epoch) time.
 */
#ifndef HIL_VECU_H
#define HIL_VECU_H

#include <stdint.h>

#define VECU_MAX_DLC 8u

/* implemented by the application */
extern const uint32_t APP_TASK_PERIOD_US;
void app_init(void);
void app_rx(uint32_t id, const uint8_t *data, uint8_t dlc);
void app_tick(void);

/* implemented by the HAL */
int vecu_send(uint32_t id, const uint8_t *data, uint8_t dlc);
uint64_t vecu_now_us(void);

#endif
