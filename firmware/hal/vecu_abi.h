/* The in-process C ABI: how the Python runtime (hil/runtime/firmware_node.py) steps a vECU in virtual time.
 * Any shared library that exports these can be loaded with `hil run --tcu-lib LIB.so`; ours is hal/vecu_inprocess.c
 * around the unchanged application. The harness moves frames and time only:
 *
 *   vecu_lib_abi()            VECU_ABI_VERSION (the harness refuses another);
 *   vecu_lib_task_period_us() the application's task period;
 *   vecu_lib_init()           reset and app_init(); time 0;
 *   vecu_lib_rx(now, ...)     one frame received at `now` (us), in bus order;
 *   vecu_lib_step(now)        time advances to `now` (us, never backwards): one app_tick() for each multiple of the
 *                             task period in (last step, now] (at 0 too on the first call);
 *   vecu_lib_tx(...)          the next frame the application sent, oldest first: 1, or 0 when there is none;
 *   vecu_lib_stats()          optional: a JSON object of the firmware's own counters, for the report.
 *
 * One instance per loaded library (the application has static state, as firmware does). */
#ifndef HIL_VECU_ABI_H
#define HIL_VECU_ABI_H

#include <stdint.h>

#define VECU_ABI_VERSION 1u

uint32_t vecu_lib_abi(void);
uint32_t vecu_lib_task_period_us(void);
void vecu_lib_init(void);
void vecu_lib_rx(uint64_t now_us, uint32_t id, const uint8_t *data, uint8_t dlc);
void vecu_lib_step(uint64_t now_us);
int vecu_lib_tx(uint32_t *id, uint8_t *data, uint8_t *dlc);
const char *vecu_lib_stats(void);

#endif
