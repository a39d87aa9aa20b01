/* fes-ilc stimulator firmware for the Arduino Nano (ATmega328P @ 16 MHz).
 *
 * Speaks FSP/1 (docs/PROTOCOL.md) over the UART at 115200 8N1 and
 * generates charge-balanced biphasic pulses at 40 Hz from Timer1.
 *
 * Pins (see README.md):
 *   PB1 / D9  (OC1A)  phase + (H-bridge side A), active high
 *   PB2 / D10 (OC1B)  phase - (H-bridge side B), active high
 *   PD7 / D7          STIM_EN: high only while armed (output-stage enable)
 *   PB5 / D13         on-board LED: driven low, unused (see below)
 *   PD2 / D2  (INT0)  stop button, active low, internal pull-up
 *   ADC0 / A0         goniometer
 *   PD0/PD1           UART RX/TX (USB serial on the Nano)
 *
 * Pulse edges are produced by the Timer1 output-compare hardware (set/clear on
 * compare match), not by software, so their timing is exact to one timer tick
 * (0.5 us) independent of interrupt latency. The interrupt handlers only
 * program the next edge.
 *
 * PORTB is never written while a pulse may be running (except by the late-edge
 * guard): the enable output lives on PORTD. (On the AVR a PORTB write cannot
 * disturb pins owned by the compare unit, but simavr 1.6 re-drives every PORTB
 * output pin from PORTB on each write, so this keeps the simulation faithful.)
 */
#include "config.h"
#include "fsp.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <stdbool.h>
#include <stdint.h>
#include <util/atomic.h>
#ifdef TEST_SLOW_ISR
#include <util/delay.h>
#endif

#define PIN_POS PB1
#define PIN_NEG PB2
#define PIN_LED PB5
#define OUT_MASK (_BV(PIN_POS) | _BV(PIN_NEG) | _BV(PIN_LED)) /* on PORTB */
#define PIN_EN PD7                                            /* on PORTD */
#define PIN_BTN PD2

/* Timer1: prescaler 8 -> 2 MHz, one tick = 0.5 us. */
#define TICKS_PER_US 2u
#define PERIOD_TICKS ((uint16_t)(F_CPU / 8u / PULSE_HZ)) /* 50000 = 25 ms */
#define GAP_TICKS ((uint16_t)(INTERPHASE_GAP_US * TICKS_PER_US))
/* A pending pulse start closer than this is not cancelled any more (it runs to
 * its charge-balanced end): we cannot change the compare unit safely that late. */
#define CANCEL_MARGIN_TICKS 20u

#if (2u * HARD_MAX_PW_US + INTERPHASE_GAP_US) * 2u >= F_CPU / 8u / PULSE_HZ
#error "pulse does not fit in the period"
#endif

/* ------------------------------------------------------------------------ */
/* Reset: force outputs low before anything else.                            */

uint8_t mcusr_at_reset __attribute__((section(".noinit")));

/* Runs before the C runtime initialises .data/.bss (i.e. a few microseconds
 * after reset). Pins are high-impedance after reset; the output stage has
 * pull-downs (README), and we drive them low here at once. */
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void)
{
    PORTB &= (uint8_t)~OUT_MASK;
    DDRB |= OUT_MASK;
    PORTD &= (uint8_t)~_BV(PIN_EN);
    DDRD |= _BV(PIN_EN);
    mcusr_at_reset = MCUSR;
    MCUSR = 0;
    wdt_disable(); /* a watchdog reset leaves the WDT running: stop it first */
}

/* ------------------------------------------------------------------------ */
/* Board clock: Timer2 CTC at 1 kHz.                                          */

static volatile uint32_t g_ms;

/* All interrupt handlers are kept short (no division, no loops): the Timer1
 * handlers must run within PW_MIN_US of their compare match. */
ISR(TIMER2_COMPA_vect)
{
    static uint8_t adc_div;
    g_ms++;
    if (++adc_div >= ANGLE_PERIOD_MS) {
        adc_div = 0;
        ADCSRA |= _BV(ADSC); /* start a goniometer conversion */
    }
}

static uint32_t millis(void)
{
    uint32_t ms;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { ms = g_ms; }
    return ms;
}

/* ------------------------------------------------------------------------ */
/* ADC                                                                       */

static volatile uint16_t g_adc_value;
static volatile uint32_t g_adc_time;
static volatile bool g_adc_ready;

ISR(ADC_vect)
{
    g_adc_value = ADC;
    g_adc_time = g_ms;
    g_adc_ready = true;
}

/* ------------------------------------------------------------------------ */
/* Pulse generator (Timer1, normal mode, free running 16 bit).               */

enum { PH_WAIT_START, PH_POS };

static volatile uint16_t g_next_pw_ticks; /* pulse width for the next period, 0 = none */
static uint16_t t_start;                  /* tick of the next / current period start */
static uint16_t t_sched;                  /* tick when t_start was programmed */
static uint16_t cur_pw;                   /* pulse width latched for this period */
static uint8_t a_phase;
static uint16_t b_end;
static uint8_t b_phase; /* 0 idle, 1 waiting for the rising edge, 2 waiting for the falling edge */

#define COM1A_SET (_BV(COM1A1) | _BV(COM1A0))
#define COM1A_CLR (_BV(COM1A1))
#define COM1B_SET (_BV(COM1B1) | _BV(COM1B0))
#define COM1B_CLR (_BV(COM1B1))
#define COM1A_OFF 0
#define COM1A_MASK (_BV(COM1A1) | _BV(COM1A0))
#define COM1B_MASK (_BV(COM1B1) | _BV(COM1B0))

/* Compare-output discipline (also keeps simavr's timer model exact): the COM
 * mode of a channel is "set on match" only while its pin is low, "clear on
 * match" only while it is high, and disconnected (pin = PORTB = 0) when idle.
 * COM bits are changed before the OCR register is written. */
static void schedule_next_period(void)
{
    t_start += PERIOD_TICKS;
    t_sched = TCNT1;
    cur_pw = g_next_pw_ticks;
    TCCR1A = (uint8_t)((TCCR1A & ~COM1A_MASK) | (cur_pw ? COM1A_SET : COM1A_OFF));
    OCR1A = t_start;
    a_phase = PH_WAIT_START;
}

/* If a handler runs so late that the falling edge it programs is already
 * (nearly) due, the compare match would be missed and the phase would last a
 * whole timer wrap (32 ms). Guard: end the phase now by disconnecting the
 * compare unit, which hands the pin to PORTB (= 0). The PORTB write before it
 * changes nothing on the AVR (the bit is already 0); simavr 1.6 re-drives the
 * PORTB output pins on every PORTB write, which keeps its pin model in step.
 * Only called while the other phase pin is low. */
#define LATE_GUARD_TICKS 4u

static inline void force_low(uint8_t pin, uint8_t com_mask)
{
    PORTB &= (uint8_t)~_BV(pin);
    TCCR1A = (uint8_t)(TCCR1A & ~com_mask);
}

static uint16_t b_start, b_pw;

ISR(TIMER1_COMPA_vect)
{
    if (a_phase == PH_WAIT_START && cur_pw) {
        /* The hardware has just raised PB1 at t_start. Program its fall and
         * the negative phase on PB2. */
        uint16_t t0 = t_start;
        uint16_t pw = cur_pw;
        TCCR1A = (uint8_t)((TCCR1A & ~COM1A_MASK) | COM1A_CLR);
        OCR1A = t0 + pw;
        uint16_t late = TCNT1 - t0;
        bool forced = late + LATE_GUARD_TICKS >= pw;
        if (forced) {
            force_low(PIN_POS, COM1A_MASK);
            pw = late; /* balance the negative phase against what was delivered */
        }
        b_pw = pw;
        b_start = t0 + pw + GAP_TICKS;
        b_end = b_start + pw;
        OCR1B = b_start; /* COM1B is disconnected here */
        TCCR1A = (uint8_t)((TCCR1A & ~COM1B_MASK) | COM1B_SET);
        TIFR1 = _BV(OCF1B);
        b_phase = 1;
        TIMSK1 |= _BV(OCIE1B);
        if (forced)
            schedule_next_period();
        else
            a_phase = PH_POS;
    } else {
        /* End of the positive phase, or a period without a pulse. */
        schedule_next_period();
    }
}

ISR(TIMER1_COMPB_vect)
{
    if (b_phase == 1) {
        TCCR1A = (uint8_t)((TCCR1A & ~COM1B_MASK) | COM1B_CLR);
        OCR1B = b_end;
        uint16_t late = TCNT1 - b_start;
        if (late + LATE_GUARD_TICKS >= b_pw) {
            force_low(PIN_NEG, COM1B_MASK);
            TIMSK1 &= (uint8_t)~_BV(OCIE1B);
            b_phase = 0;
        } else {
            b_phase = 2;
        }
    } else {
        TCCR1A = (uint8_t)(TCCR1A & ~COM1B_MASK); /* pin low: disconnect */
        TIMSK1 &= (uint8_t)~_BV(OCIE1B);
        b_phase = 0;
    }
}

static void pulses_init(void)
{
    TCCR1A = 0; /* normal mode, compare outputs disconnected: pins = PORTB = 0 */
    TCCR1B = 0;
    TCNT1 = 0;
    g_next_pw_ticks = 0;
    cur_pw = 0;
    t_start = 2000; /* first period starts 1 ms after init */
    t_sched = 0;
    OCR1A = t_start;
    OCR1B = 0xFFFF;
    a_phase = PH_WAIT_START;
    b_phase = 0;
    TIFR1 = _BV(OCF1A) | _BV(OCF1B) | _BV(TOV1);
    TIMSK1 = _BV(OCIE1A);
    TCCR1B = _BV(CS11); /* clk/8 */
}

/* Set the pulse width for the following periods (us, already validated). */
static void pulses_set(uint16_t pw_us)
{
    uint16_t ticks = (uint16_t)(pw_us * TICKS_PER_US);
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { g_next_pw_ticks = ticks; }
}

/* Cancel a pulse that is programmed but has not started. Interrupts must be
 * disabled. */
static inline void cancel_pending_pulse(void)
{
    g_next_pw_ticks = 0;
    if (a_phase == PH_WAIT_START && cur_pw) {
        uint16_t elapsed = TCNT1 - t_sched;
        uint16_t wait = t_start - t_sched;
        if (elapsed < wait && (uint16_t)(wait - elapsed) > CANCEL_MARGIN_TICKS) {
            TCCR1A = (uint8_t)(TCCR1A & ~COM1A_MASK); /* pin still low: disconnect */
            cur_pw = 0;
        }
    }
}

/* Zero the output: no new pulse starts from now on. A pulse already under way
 * (or starting within CANCEL_MARGIN_TICKS) runs to its charge-balanced end,
 * at most 2 * 1000 + 100 us. */
static void pulses_stop(void)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { cancel_pending_pulse(); }
}

/* ------------------------------------------------------------------------ */
/* UART: interrupt-driven RX and TX ring buffers.                             */

#define RX_SIZE 128u
#define TX_SIZE 128u
static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t rx_overruns;
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail;

ISR(USART_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t b = UDR0;
#ifdef TEST_SLOW_ISR
    /* test hook only (tests/firmware_sim.rs): a handler that hogs the CPU for
     * TEST_SLOW_ISR us per received byte, to exercise the late-edge guard */
    _delay_us(TEST_SLOW_ISR);
#endif
    uint8_t next = (uint8_t)((rx_head + 1) % RX_SIZE);
    if (status & (_BV(FE0) | _BV(DOR0)))
        rx_overruns++;
    if (next != rx_tail) {
        rx_buf[rx_head] = b;
        rx_head = next;
    } else {
        rx_overruns++;
    }
}

ISR(USART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
    } else {
        UDR0 = tx_buf[tx_tail];
        tx_tail = (uint8_t)((tx_tail + 1) % TX_SIZE);
    }
}

static void uart_init(void)
{
    /* U2X: UBRR = F_CPU / (8 * BAUD) - 1 = 16 -> 117647 baud (+2.1 %),
     * the standard Arduino setting (within the receiver's tolerance). */
    UBRR0 = (uint16_t)((F_CPU + 4u * BAUD) / (8u * BAUD) - 1u);
    UCSR0A = _BV(U2X0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

static uint8_t tx_free(void)
{
    uint8_t h, t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        h = tx_head;
        t = tx_tail;
    }
    return (uint8_t)(TX_SIZE - 1u - (uint8_t)((h - t) % TX_SIZE));
}

static void uart_put(uint8_t b)
{
    uint8_t next = (uint8_t)((tx_head + 1) % TX_SIZE);
    while (next == tx_tail)
        ; /* buffer full: the UDRE interrupt drains it (<= 11 ms; the WDT catches a hang) */
    tx_buf[tx_head] = b;
    tx_head = next;
    UCSR0B |= _BV(UDRIE0);
}

static int rx_get(void)
{
    int r = -1;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        if (rx_head != rx_tail) {
            r = rx_buf[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1) % RX_SIZE);
        }
    }
    return r;
}

/* ------------------------------------------------------------------------ */
/* Protocol state.                                                           */

static uint8_t state = FSP_STATE_IDLE;
static uint16_t armed_max_us;
static uint16_t watchdog_ms = DEFAULT_WATCHDOG_MS;
static uint16_t applied_us;
static uint32_t last_valid_ms;
static uint8_t unsolicited_seq; /* device counter for FAULT / ANGLE frames */
static bool button_latched;
static volatile bool g_button_event;
static uint16_t bad_frames_total;
static uint8_t bad_frames_window;
static uint32_t bad_window_start;
static bool bad_reported_in_window;
static uint16_t angle_dropped;

static void send_frame(uint8_t type, uint8_t seq, const uint8_t *body, uint8_t len)
{
    uint8_t out[FSP_MAX_ENCODED];
    size_t n = fsp_build(type, seq, body, len, out);
    for (size_t i = 0; i < n; i++)
        uart_put(out[i]);
}

static void send_ack(uint8_t seq)
{
    uint8_t body[2 + 2 * N_CHANNELS];
    body[0] = seq;
    body[1] = state;
    body[2] = (uint8_t)(applied_us & 0xFF);
    body[3] = (uint8_t)(applied_us >> 8);
    send_frame(FSP_ACK, seq, body, sizeof body);
}

static void send_fault(uint8_t code, uint16_t detail)
{
    uint8_t body[3] = {code, (uint8_t)(detail & 0xFF), (uint8_t)(detail >> 8)};
    send_frame(FSP_FAULT, unsolicited_seq++, body, sizeof body);
}

static void send_info(uint8_t seq)
{
    static const char ver[] = FW_VERSION;
    uint8_t body[5 + sizeof ver - 1];
    body[0] = FSP_PROTO;
    body[1] = N_CHANNELS;
    body[2] = (uint8_t)(HARD_MAX_PW_US & 0xFF);
    body[3] = (uint8_t)(HARD_MAX_PW_US >> 8);
    body[4] = PULSE_HZ;
    for (uint8_t i = 0; i < sizeof ver - 1; i++)
        body[5 + i] = (uint8_t)ver[i];
    send_frame(FSP_INFO, seq, body, sizeof body);
}

static void enable_pin(bool on)
{
    if (on)
        PORTD |= _BV(PIN_EN);
    else
        PORTD &= (uint8_t)~_BV(PIN_EN);
}

/* Output zero and leave the armed state (to `new_state`). */
static void output_off(uint8_t new_state)
{
    pulses_stop();
    applied_us = 0;
    state = new_state;
    enable_pin(false);
}

static bool button_pressed(void) { return !(PIND & _BV(PIN_BTN)); }

ISR(INT0_vect)
{
    /* Stop at once from the interrupt; the main loop reports FAULT 3. */
    cancel_pending_pulse();
    PORTD &= (uint8_t)~_BV(PIN_EN);
    g_button_event = true;
}

static uint16_t rd16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }

static void bad_frame(uint32_t now)
{
    if (bad_frames_total < 0xFFFF)
        bad_frames_total++;
    if (now - bad_window_start >= 1000u) {
        bad_window_start = now;
        bad_frames_window = 0;
        bad_reported_in_window = false;
    }
    if (bad_frames_window < 0xFF)
        bad_frames_window++;
    if (bad_frames_window >= BAD_FRAMES_PER_S_FAULT && !bad_reported_in_window) {
        bad_reported_in_window = true;
        send_fault(FSP_FAULT_BAD_FRAMES, bad_frames_total);
    }
}

static void handle_frame(const uint8_t *f, uint8_t n, uint32_t now)
{
    if (n < 4) {
        bad_frame(now);
        return;
    }
    uint16_t crc = fsp_crc16(f, (size_t)(n - 2));
    if (crc != rd16(f + n - 2)) {
        bad_frame(now);
        return;
    }
    uint8_t type = f[0], seq = f[1];
    const uint8_t *body = f + 2;
    uint8_t blen = (uint8_t)(n - 4);

    switch (type) {
    case FSP_HELLO:
        if (blen != 1) {
            bad_frame(now);
            return;
        }
        send_info(seq);
        break;
    case FSP_ARM: {
        if (blen != 4) {
            bad_frame(now);
            return;
        }
        uint16_t max = rd16(body), wd = rd16(body + 2);
        if (max > HARD_MAX_PW_US)
            max = HARD_MAX_PW_US;
        if (wd == 0)
            wd = DEFAULT_WATCHDOG_MS;
        if (wd < MIN_WATCHDOG_MS)
            wd = MIN_WATCHDOG_MS;
        if (wd > MAX_WATCHDOG_MS)
            wd = MAX_WATCHDOG_MS;
        if (button_pressed()) {
            /* cannot arm while the stop button is held */
            output_off(FSP_STATE_FAULT);
            button_latched = true;
            send_ack(seq);
            send_fault(FSP_FAULT_STOP_BUTTON, 0);
            return;
        }
        button_latched = false;
        armed_max_us = max;
        watchdog_ms = wd;
        applied_us = 0;
        pulses_stop(); /* also cancels a pulse latched under the previous limit */
        last_valid_ms = now;
        state = FSP_STATE_ARMED;
        enable_pin(true);
        send_ack(seq);
        break;
    }
    case FSP_SET: {
        if (blen != 2 * N_CHANNELS) {
            bad_frame(now);
            return;
        }
        uint16_t req = rd16(body);
        bool over = false;
        if (state == FSP_STATE_ARMED) {
            last_valid_ms = now;
            uint16_t pw = req;
            if (pw > armed_max_us) {
                pw = armed_max_us;
                over = true;
            }
            if (pw > HARD_MAX_PW_US)
                pw = HARD_MAX_PW_US;
            if (pw < PW_MIN_US)
                pw = 0;
            applied_us = pw;
            pulses_set(pw);
        }
        send_ack(seq);
        if (over)
            send_fault(FSP_FAULT_OVER_LIMIT, req);
        break;
    }
    case FSP_STOP:
        if (blen != 0) {
            bad_frame(now);
            return;
        }
        /* Always obeyed. A latched fault stays visible (state 2) until ARM. */
        output_off(state == FSP_STATE_FAULT ? FSP_STATE_FAULT : FSP_STATE_IDLE);
        send_ack(seq);
        break;
    case FSP_PING:
        if (blen != 0) {
            bad_frame(now);
            return;
        }
        if (state == FSP_STATE_ARMED)
            last_valid_ms = now;
        send_ack(seq);
        break;
    default:
        bad_frame(now);
        break;
    }
}

/* Frame accumulator for the COBS stream. */
static uint8_t enc_buf[FSP_MAX_ENCODED];
static uint8_t enc_len;
static bool enc_overflow;

static void rx_byte(uint8_t b, uint32_t now)
{
    if (b != 0) {
        if (enc_len < sizeof enc_buf)
            enc_buf[enc_len++] = b;
        else
            enc_overflow = true;
        return;
    }
    if (enc_overflow) {
        bad_frame(now);
    } else if (enc_len > 0) { /* empty frames (repeated delimiters) are ignored */
        uint8_t dec[FSP_MAX_DECODED];
        int n = fsp_cobs_decode(enc_buf, enc_len, dec, sizeof dec);
        if (n < 0)
            bad_frame(now);
        else
            handle_frame(dec, (uint8_t)n, now);
    }
    enc_len = 0;
    enc_overflow = false;
}

static void send_angle(uint32_t t_ms, uint16_t adc)
{
    int32_t cdeg = ((int32_t)adc - ADC_ZERO) * ADC_GAIN_NUM / ADC_GAIN_DEN;
    if (cdeg > 32767)
        cdeg = 32767;
    if (cdeg < -32768)
        cdeg = -32768;
    uint8_t body[6] = {(uint8_t)t_ms, (uint8_t)(t_ms >> 8), (uint8_t)(t_ms >> 16),
                       (uint8_t)(t_ms >> 24), (uint8_t)((uint16_t)cdeg & 0xFF),
                       (uint8_t)((uint16_t)cdeg >> 8)};
    /* ANGLE frames are never allowed to block replies: drop when the TX buffer is busy. */
    if (tx_free() < FSP_MAX_ENCODED) {
        angle_dropped++;
        return;
    }
    send_frame(FSP_ANGLE, unsolicited_seq++, body, sizeof body);
}

int main(void)
{
    /* outputs already low (early_init) */
    PORTD |= _BV(PIN_BTN); /* pull-up for the stop button */
    DDRD &= (uint8_t)~_BV(PIN_BTN);

    pulses_init();

    /* Timer2: CTC, clk/128, OCR2A = 124 -> 1 kHz board clock */
    TCCR2A = _BV(WGM21);
    OCR2A = 124;
    TIMSK2 = _BV(OCIE2A);
    TCCR2B = _BV(CS22) | _BV(CS20);

    /* ADC: AVCC reference, channel 0, clk/128 (125 kHz), interrupt */
    ADMUX = _BV(REFS0);
    DIDR0 = _BV(ADC0D);
    ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);

    /* INT0 on the falling edge (button pressed) */
    EICRA = _BV(ISC01);
    EIFR = _BV(INTF0);
    EIMSK = _BV(INT0);

    uart_init();
    wdt_enable(WDTO_250MS);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();

    for (;;) {
        wdt_reset();
        uint32_t now = millis();

        int c;
        while ((c = rx_get()) >= 0)
            rx_byte((uint8_t)c, now);

        /* stop button: interrupt edge or level (the level also catches a held button) */
        if (g_button_event || button_pressed()) {
            g_button_event = false;
            if (!button_latched) {
                button_latched = true;
                output_off(FSP_STATE_FAULT);
                send_fault(FSP_FAULT_STOP_BUTTON, 0);
            }
        }

        /* communication watchdog */
        if (state == FSP_STATE_ARMED && (uint32_t)(now - last_valid_ms) > watchdog_ms) {
            output_off(FSP_STATE_FAULT);
            send_fault(FSP_FAULT_WATCHDOG, watchdog_ms);
        }

        if (g_adc_ready) {
            uint16_t v;
            uint32_t t;
            ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
            {
                v = g_adc_value;
                t = g_adc_time;
                g_adc_ready = false;
            }
            send_angle(t, v);
        }

        /* sleep until the next interrupt (1 kHz tick at the latest) */
        cli();
        if (rx_head == rx_tail && !g_adc_ready && !g_button_event) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
