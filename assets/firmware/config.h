/* Compile-time configuration of the fes-ilc stimulator firmware.
 * Every value can be overridden from the make command line, e.g.
 *   make -C assets/firmware CFLAGS_EXTRA='-DADC_ZERO=200'
 */
#ifndef CONFIG_H
#define CONFIG_H

#ifndef F_CPU
#define F_CPU 16000000UL
#endif

#define FW_VERSION "1.0"
#define N_CHANNELS 1
#define HARD_MAX_PW_US 1000u   /* absolute pulse-width limit, never exceeded */
#define PULSE_HZ 40u           /* pulse rate per channel */
#define BAUD 115200UL

#ifndef PW_MIN_US
#define PW_MIN_US 20u          /* requests 1..PW_MIN_US-1 are applied as 0 (no pulse) */
#endif
#ifndef INTERPHASE_GAP_US
#define INTERPHASE_GAP_US 100u /* gap between the positive and the negative phase */
#endif
#ifndef DEFAULT_WATCHDOG_MS
#define DEFAULT_WATCHDOG_MS 100u /* used when ARM asks for watchdog_ms = 0 */
#endif
#define MIN_WATCHDOG_MS 20u
#define MAX_WATCHDOG_MS 5000u

/* Goniometer calibration (linear):
 *   angle_cdeg = (adc - ADC_ZERO) * ADC_GAIN_NUM / ADC_GAIN_DEN
 * Default: 10 kOhm single-turn pot with 300 degrees of electrical travel over
 * 0..5 V (AVCC reference), 1023 counts = 300.00 degrees = 30000 cdeg, and the pot
 * mounted so that full elbow extension reads about 1.0 V (count 205). */
#ifndef ADC_ZERO
#define ADC_ZERO 205
#endif
#ifndef ADC_GAIN_NUM
#define ADC_GAIN_NUM 30000L
#endif
#ifndef ADC_GAIN_DEN
#define ADC_GAIN_DEN 1023L
#endif
#define ANGLE_PERIOD_MS 10u    /* 100 Hz */

/* Bad-frame reporting: FAULT 2 when at least this many corrupt frames arrive
 * within one second (at most one FAULT 2 per second). */
#define BAD_FRAMES_PER_S_FAULT 5u

#endif
