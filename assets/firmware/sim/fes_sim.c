/* fes_sim: run the fes-ilc stimulator firmware in simavr, in real time.
 *
 *   fes_sim [options] build/fes_stim.elf
 *
 * - the firmware UART0 is connected to a pseudo-terminal; its path is printed
 *   as the first line on stdout ("/dev/pts/N"), so a host can open it like the
 *   USB serial port of a real Nano;
 * - the simulation is paced to wall-clock time (unless --fast);
 * - every level change of the output pins PB1 (phase +), PB2 (phase -) and
 *   PD7 (EN) is written to the --edges CSV with its exact CPU cycle:
 *       cycle,time_us,pin,level
 *   button presses/releases are logged in the same file as pin "BTN";
 * - --uart-log FILE writes every UART byte: cycle,time_us,dir(rx|tx),byte
 *   (rx = host -> firmware, timestamped when the byte reaches the AVR's UART);
 * - the stop button (PD2, active low) is pressed for --button-hold-ms (50) on
 *   SIGUSR1, or at simulated time --button-at-ms T;
 * - the goniometer voltage on ADC0 is --adc-mv MV (fixed), or read from
 *   --adc-file FILE with lines "t_ms mv" (piecewise constant, sorted);
 * - or, with --arm SUBJECT, it comes from a simulated forearm driven by the
 *   pulses the firmware actually produces (see "Simulated forearm" below):
 *   every PB1 phase that starts while STIM_EN (PD7) is high sets the pulse width
 *   held by the muscle model until the next pulse; without a pulse for 1.5
 *   periods the input is 0. The model's goniometer angle is converted to the
 *   ADC0 voltage with the inverse of the firmware's calibration (config.h), so
 *   the firmware's ANGLE frames carry it. --arm-log FILE writes
 *   t_ms,pw_us,theta_deg,meas_deg,adc_mv every 10 ms.
 * - SIGTERM / SIGINT end the run cleanly (files flushed); --run-ms T ends it
 *   after T ms of simulated time; --fast runs unpaced (as fast as possible);
 *   --verbose shows simavr's own log.
 *
 * Known simavr 1.6 limitation: its UART model ignores U2X and counts 11 bits
 * per character, so the simulated link carries ~5.3 kB/s (187 us per byte)
 * instead of the real 11.7 kB/s. Timing tests only rely on the board's own clock.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <fcntl.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_ioport.h>
#include <avr_timer.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_irq.h>

#define FREQ 16000000ULL

static avr_t *avr;
static FILE *edges_f, *uart_f;
static volatile sig_atomic_t g_quit, g_button_req;
static int pty_master = -1, pty_slave = -1;
static int uart_xon = 1;
static int levels[16] = {0}; /* 0..7: PORTB pins, 8..15: PORTD pins */

/* host -> AVR bytes waiting for the UART to accept them */
static uint8_t in_q[4096];
static size_t in_head, in_tail;
/* AVR -> host bytes waiting to be written to the pty */
static uint8_t out_q[65536];
static size_t out_len;

static double t_us(avr_cycle_count_t c) { return (double)c * 1e6 / (double)FREQ; }

static void on_sig(int s)
{
    if (s == SIGUSR1)
        g_button_req = 1;
    else
        g_quit = 1;
}

/* ------------------------------------------------------------------------ */
/* Simulated forearm (--arm): the structure of docs/SUBJECT.md (recruitment curve,
 * critically damped activation dynamics, moment scaling, fatigue, vertical-plane
 * mechanics with gravity, passive stiffness/damping, joint-limit springs and
 * spasticity) with its built-in parameter sets. A plain C port of
 * src/plant/arm.rs (RK4, 1 ms step), without disturbance and dropouts. */

struct arm_params {
    const char *name;
    double m, lc, J, Ke, Kf, th0, B, k1, k2, k3, k4, th_max, u_dead, u_sat, c1, wn, th_opt, wl, cv,
        Gs, vth, Tfat, Trec, phi_min;
};

static const struct arm_params ARM_SUBJECTS[] = {
    {"unimpaired-1", 1.89, 0.173, 0.088, 1.0, 1.0, 0.35, 0.30, 2, 10, 2, 10, 2.44, 120, 450, 9.0,
     10, 1.57, 2.2, 0.10, 0.0, 0.0, 60, 60, 0.4},
    {"unimpaired-2", 1.24, 0.158, 0.048, 0.6, 0.6, 0.35, 0.25, 2, 10, 2, 10, 2.44, 100, 400, 6.0,
     11, 1.57, 2.2, 0.10, 0.0, 0.0, 60, 60, 0.4},
    {"stroke-1", 2.02, 0.170, 0.090, 3.0, 1.0, 0.52, 0.35, 2, 10, 2, 10, 2.2, 150, 500, 6.0, 6,
     1.57, 2.2, 0.15, 0.3, 0.5, 40, 80, 0.3},
    {"stroke-2", 1.41, 0.153, 0.051, 4.0, 0.8, 0.61, 0.45, 2, 10, 2, 10, 2.1, 180, 600, 5.0, 5,
     1.57, 2.2, 0.15, 0.6, 0.3, 30, 90, 0.3},
};

struct arm_state {
    double th, om, z, zd, phi;
};

static const struct arm_params *arm_p;
static struct arm_state arm_s;
static double arm_c2, arm_c3;
static double arm_noise_deg = 0.3, arm_offset_deg = 2.5;
static int arm_fatigue = 1;
static FILE *arm_f;
static uint64_t arm_rng = 0x2545F4914F6CDD1DULL;
/* pulses seen on the pins */
static avr_cycle_count_t pos_rise_cycle;
static int pos_rise_enabled;
static double held_pw_us;
static avr_cycle_count_t held_since_cycle;
static int have_pulse;
static double arm_peak_pw_us;
static unsigned long arm_pulses;

static double irc(double u)
{
    if (u <= 0)
        return 0;
    double e = exp(arm_c2 * u);
    return arm_p->c1 * (e - 1.0) / (e + arm_c3);
}

static void irc_init(void)
{
    /* h(u_dead) = 5 %, h(u_sat) = 95 % of c1: solve for c3 by bisection in log c3 */
    double ratio = arm_p->u_sat / arm_p->u_dead, lo = log(1e-9), hi = log(1e9);
    for (int i = 0; i < 200; i++) {
        double mid = 0.5 * (lo + hi), c3 = exp(mid);
        double f = log(19.0 * c3 + 20.0) / log(c3 / 19.0 + 20.0 / 19.0) - ratio;
        if (f > 0)
            lo = mid;
        else
            hi = mid;
    }
    arm_c3 = exp(0.5 * (lo + hi));
    arm_c2 = log(19.0 * arm_c3 + 20.0) / arm_p->u_sat;
}

static struct arm_state arm_deriv(const struct arm_state *s, double demand)
{
    const struct arm_params *p = arm_p;
    double k = s->th < p->th0 ? p->Ke : p->Kf;
    double sp = p->Gs * fmax(0.0, -s->om - p->vth);
    double passive = -p->m * 9.81 * p->lc * sin(s->th) - p->B * s->om - k * (s->th - p->th0) +
                     p->k1 * exp(-p->k2 * s->th) - p->k3 * exp(-p->k4 * (p->th_max - s->th)) + sp;
    double a = (s->th - p->th_opt) / p->wl;
    double fm = exp(-a * a) * fmax(0.0, 1.0 - p->cv * s->om);
    double phi = arm_fatigue ? s->phi : 1.0;
    double muscle = phi * fm * fmax(0.0, s->z);
    double r = fmin(1.0, fmax(0.0, s->z / p->c1));
    struct arm_state d = {
        .th = s->om,
        .om = (muscle + passive) / p->J,
        .z = s->zd,
        .zd = p->wn * p->wn * (demand - s->z) - 2.0 * p->wn * s->zd,
        .phi = arm_fatigue ? (p->phi_min - s->phi) * r / p->Tfat + (1.0 - s->phi) * (1.0 - r) / p->Trec
                           : 0.0,
    };
    return d;
}

static struct arm_state arm_add(const struct arm_state *a, const struct arm_state *b, double k)
{
    struct arm_state r = {a->th + k * b->th, a->om + k * b->om, a->z + k * b->z, a->zd + k * b->zd,
                          a->phi + k * b->phi};
    return r;
}

static void arm_step(double h, double pw_us)
{
    double demand = irc(pw_us);
    struct arm_state s = arm_s;
    struct arm_state k1 = arm_deriv(&s, demand);
    struct arm_state t = arm_add(&s, &k1, h / 2);
    struct arm_state k2 = arm_deriv(&t, demand);
    t = arm_add(&s, &k2, h / 2);
    struct arm_state k3 = arm_deriv(&t, demand);
    t = arm_add(&s, &k3, h);
    struct arm_state k4 = arm_deriv(&t, demand);
    arm_s.th += h / 6 * (k1.th + 2 * k2.th + 2 * k3.th + k4.th);
    arm_s.om += h / 6 * (k1.om + 2 * k2.om + 2 * k3.om + k4.om);
    arm_s.z += h / 6 * (k1.z + 2 * k2.z + 2 * k3.z + k4.z);
    arm_s.zd += h / 6 * (k1.zd + 2 * k2.zd + 2 * k3.zd + k4.zd);
    arm_s.phi += h / 6 * (k1.phi + 2 * k2.phi + 2 * k3.phi + k4.phi);
    arm_s.phi = fmin(1.0, fmax(arm_p->phi_min, arm_s.phi));
}

static double gauss(void)
{
    /* xorshift64* + Box-Muller: deterministic goniometer noise */
    double u[2];
    for (int i = 0; i < 2; i++) {
        arm_rng ^= arm_rng >> 12;
        arm_rng ^= arm_rng << 25;
        arm_rng ^= arm_rng >> 27;
        u[i] = ((double)((arm_rng * 0x2545F4914F6CDD1DULL) >> 11) + 0.5) / 9007199254740992.0;
    }
    return sqrt(-2.0 * log(u[0])) * cos(2.0 * M_PI * u[1]);
}

/* Firmware calibration (config.h defaults; override with --adc-zero etc.):
 *   angle_cdeg = (adc - ADC_ZERO) * GAIN_NUM / GAIN_DEN
 * simavr converts the ADC0 input as adc = mv * 1023 / AVCC (AVCC = 5000 mV). */
static double cal_zero = 205, cal_num = 30000, cal_den = 1023;

static uint32_t angle_to_mv(double deg)
{
    double adc = cal_zero + deg * 100.0 * cal_den / cal_num;
    double mv = (adc + 0.5) * 5000.0 / 1023.0; /* middle of the ADC code */
    if (mv < 0)
        mv = 0;
    if (mv > 5000)
        mv = 5000;
    return (uint32_t)mv;
}

static double arm_meas_deg;

/* Input to the muscle now: the width of the latest pulse, held until the next
 * one; 0 when no pulse came for 1.5 periods (stimulation stopped). */
static double arm_input_us(avr_cycle_count_t now)
{
    if (!have_pulse || now - held_since_cycle > (avr_cycle_count_t)(FREQ * 0.0375))
        return 0.0;
    return held_pw_us;
}

/* The goniometer voltage on ADC0 (updated every millisecond). */
static void arm_update_adc(avr_irq_t *adc_irq)
{
    arm_meas_deg = arm_s.th * 180.0 / M_PI + arm_offset_deg + arm_noise_deg * gauss();
    avr_raise_irq(adc_irq, angle_to_mv(arm_meas_deg));
}

/* One millisecond of the forearm. */
static void arm_tick_1ms(avr_irq_t *adc_irq, double t_ms)
{
    static unsigned n;
    double u = arm_input_us(avr->cycle);
    arm_step(0.001, u);
    arm_update_adc(adc_irq);
    if (arm_f && ++n % 10 == 0)
        fprintf(arm_f, "%.0f,%.1f,%.4f,%.4f,%u\n", t_ms, u, arm_s.th * 180.0 / M_PI,
                arm_meas_deg, angle_to_mv(arm_meas_deg));
}

static int arm_init(const char *name)
{
    for (size_t i = 0; i < sizeof ARM_SUBJECTS / sizeof ARM_SUBJECTS[0]; i++)
        if (!strcmp(ARM_SUBJECTS[i].name, name))
            arm_p = &ARM_SUBJECTS[i];
    if (!arm_p)
        return -1;
    irc_init();
    /* start at the relaxed equilibrium: let the arm settle for 20 s unstimulated */
    arm_s = (struct arm_state){0.0, 0.0, 0.0, 0.0, 1.0};
    for (int i = 0; i < 20000; i++)
        arm_step(0.001, 0.0);
    return 0;
}

/* PB1 edges -> pulses delivered to the (simulated) output stage. */
static void arm_on_pos_edge(int level)
{
    if (level) {
        pos_rise_cycle = avr->cycle;
        pos_rise_enabled = levels[8 + 7]; /* the output stage ANDs each phase with STIM_EN */
    } else if (pos_rise_enabled) {
        held_pw_us = (double)(avr->cycle - pos_rise_cycle) * 1e6 / (double)FREQ;
        held_since_cycle = pos_rise_cycle;
        have_pulse = 1;
        arm_pulses++;
        if (held_pw_us > arm_peak_pw_us)
            arm_peak_pw_us = held_pw_us;
    }
}

static void pin_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    int pin = (int)(intptr_t)param;
    int level = (value & 0xff) ? 1 : 0;
    if (levels[pin] == level)
        return;
    levels[pin] = level;
    if (pin == 1 && arm_p)
        arm_on_pos_edge(level);
    if (edges_f)
        fprintf(edges_f, "%llu,%.4f,P%c%d,%d\n", (unsigned long long)avr->cycle,
                t_us(avr->cycle), pin < 8 ? 'B' : 'D', pin & 7, level);
}

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (uart_f)
        fprintf(uart_f, "%llu,%.4f,tx,%u\n", (unsigned long long)avr->cycle,
                t_us(avr->cycle), value & 0xff);
    if (out_len < sizeof out_q)
        out_q[out_len++] = (uint8_t)value;
}

static void xon_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    uart_xon = 1;
}

static void xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    uart_xon = 0;
}

static avr_irq_t *btn_irq, *uart_in_irq, *adc0_irq;
static int button_down;
static avr_cycle_count_t button_release_at;

/* The button is a strong external drive on PD2: declare it as the port's
 * "external" value too, otherwise simavr 1.6 re-applies the internal pull-up
 * (PORTD2 = 1) on every PORTD write and "releases" the button. */
static void drive_button_pin(int level)
{
    avr_ioport_external_t ext = {.name = 'D', .mask = 1 << 2, .value = (unsigned)(level << 2)};
    avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('D'), &ext);
    avr_raise_irq(btn_irq, level);
}

static void set_button(int down)
{
    button_down = down;
    drive_button_pin(down ? 0 : 1);
    if (edges_f)
        fprintf(edges_f, "%llu,%.4f,BTN,%d\n", (unsigned long long)avr->cycle,
                t_us(avr->cycle), down);
    fprintf(stderr, "fes_sim: stop button %s at %.3f ms\n", down ? "pressed" : "released",
            t_us(avr->cycle) / 1000.0);
}

/* ADC schedule */
struct adc_pt {
    double t_ms;
    uint32_t mv;
};
static struct adc_pt *adc_pts;
static size_t adc_n, adc_i;
static uint32_t adc_mv = 1000;

/* simavr logs to stdout by default; stdout carries the pty path, so log to stderr. */
static void stderr_logger(struct avr_t *a, const int level, const char *fmt, va_list ap)
{
    if (level > (a ? a->log : LOG_ERROR))
        return;
    vfprintf(stderr, fmt, ap);
}

/* simavr's default sleep callback usleep()s for every AVR sleep; we pace
 * ourselves (or not, with --fast), so make it a no-op. */
static void no_sleep(struct avr_t *a, avr_cycle_count_t how_long)
{
    (void)a;
    (void)how_long;
}

static void usage(void)
{
    fprintf(stderr,
            "usage: fes_sim [--edges FILE] [--uart-log FILE] [--adc-mv MV] [--adc-file FILE]\n"
            "               [--button-at-ms T] [--button-hold-ms H] [--run-ms T] [--fast] [--verbose]\n"
            "               [--arm SUBJECT [--arm-log FILE] [--arm-noise-deg D] [--arm-offset-deg D]\n"
            "                [--arm-no-fatigue] [--adc-zero N] [--adc-gain-num N] [--adc-gain-den N]]\n"
            "               FIRMWARE.elf\n");
    exit(2);
}

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static void service_pty(void)
{
    /* host -> AVR */
    if (in_head == in_tail)
        in_head = in_tail = 0;
    if (in_tail < sizeof in_q) {
        ssize_t r = read(pty_master, in_q + in_tail, sizeof in_q - in_tail);
        if (r > 0)
            in_tail += (size_t)r;
    }
    /* AVR -> host */
    if (out_len) {
        ssize_t w = write(pty_master, out_q, out_len);
        if (w > 0) {
            memmove(out_q, out_q + w, out_len - (size_t)w);
            out_len -= (size_t)w;
        }
    }
}

static void feed_uart(void)
{
    /* at most one byte per call; the UART model paces reception itself via xon/xoff */
    if (in_head < in_tail && uart_xon) {
        uint8_t b = in_q[in_head++];
        if (uart_f)
            fprintf(uart_f, "%llu,%.4f,rx,%u\n", (unsigned long long)avr->cycle,
                    t_us(avr->cycle), b);
        avr_raise_irq(uart_in_irq, b);
    }
}

int main(int argc, char **argv)
{
    const char *fw = NULL, *edges = NULL, *ulog = NULL, *adc_file = NULL;
    const char *arm_name = NULL, *arm_log = NULL;
    double button_at_ms = -1, button_hold_ms = 50, run_ms = -1;
    int fast = 0, verbose = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "--edges") && i + 1 < argc)
            edges = argv[++i];
        else if (!strcmp(a, "--uart-log") && i + 1 < argc)
            ulog = argv[++i];
        else if (!strcmp(a, "--adc-mv") && i + 1 < argc)
            adc_mv = (uint32_t)strtoul(argv[++i], NULL, 10);
        else if (!strcmp(a, "--adc-file") && i + 1 < argc)
            adc_file = argv[++i];
        else if (!strcmp(a, "--button-at-ms") && i + 1 < argc)
            button_at_ms = atof(argv[++i]);
        else if (!strcmp(a, "--button-hold-ms") && i + 1 < argc)
            button_hold_ms = atof(argv[++i]);
        else if (!strcmp(a, "--run-ms") && i + 1 < argc)
            run_ms = atof(argv[++i]);
        else if (!strcmp(a, "--arm") && i + 1 < argc)
            arm_name = argv[++i];
        else if (!strcmp(a, "--arm-log") && i + 1 < argc)
            arm_log = argv[++i];
        else if (!strcmp(a, "--arm-noise-deg") && i + 1 < argc)
            arm_noise_deg = atof(argv[++i]);
        else if (!strcmp(a, "--arm-offset-deg") && i + 1 < argc)
            arm_offset_deg = atof(argv[++i]);
        else if (!strcmp(a, "--arm-no-fatigue"))
            arm_fatigue = 0;
        else if (!strcmp(a, "--adc-zero") && i + 1 < argc)
            cal_zero = atof(argv[++i]);
        else if (!strcmp(a, "--adc-gain-num") && i + 1 < argc)
            cal_num = atof(argv[++i]);
        else if (!strcmp(a, "--adc-gain-den") && i + 1 < argc)
            cal_den = atof(argv[++i]);
        else if (!strcmp(a, "--verbose"))
            verbose = 1;
        else if (!strcmp(a, "--fast"))
            fast = 1;
        else if (a[0] == '-')
            usage();
        else
            fw = a;
    }
    if (!fw)
        usage();
    if (arm_name && arm_init(arm_name) != 0) {
        fprintf(stderr, "fes_sim: unknown --arm subject '%s' (unimpaired-1, unimpaired-2, "
                        "stroke-1, stroke-2)\n", arm_name);
        return 2;
    }
    if (arm_log) {
        arm_f = fopen(arm_log, "w");
        if (!arm_f) {
            perror(arm_log);
            return 2;
        }
        fprintf(arm_f, "t_ms,pw_us,theta_deg,meas_deg,adc_mv\n");
    }

    if (adc_file) {
        FILE *f = fopen(adc_file, "r");
        if (!f) {
            perror(adc_file);
            return 2;
        }
        size_t cap = 0;
        double t;
        unsigned mv;
        while (fscanf(f, "%lf %u", &t, &mv) == 2) {
            if (adc_n == cap) {
                cap = cap ? cap * 2 : 64;
                adc_pts = realloc(adc_pts, cap * sizeof *adc_pts);
            }
            adc_pts[adc_n].t_ms = t;
            adc_pts[adc_n].mv = mv;
            adc_n++;
        }
        fclose(f);
    }

    avr_global_logger_set(stderr_logger);
    elf_firmware_t f;
    memset(&f, 0, sizeof f);
    if (elf_read_firmware(fw, &f) != 0) {
        fprintf(stderr, "fes_sim: cannot read %s\n", fw);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) {
        fprintf(stderr, "fes_sim: simavr has no atmega328p\n");
        return 2;
    }
    avr_init(avr);
    avr->log = verbose ? LOG_TRACE : LOG_ERROR;
    avr_load_firmware(avr, &f);
    avr->frequency = (uint32_t)FREQ;
    avr->sleep = no_sleep;
    avr->vcc = avr->avcc = avr->aref = 5000;

    if (edges) {
        edges_f = fopen(edges, "w");
        if (!edges_f) {
            perror(edges);
            return 2;
        }
        fprintf(edges_f, "cycle,time_us,pin,level\n");
    }
    if (ulog) {
        uart_f = fopen(ulog, "w");
        if (!uart_f) {
            perror(ulog);
            return 2;
        }
        fprintf(uart_f, "cycle,time_us,dir,byte\n");
    }

    /* output pins: hook the port pin IRQs and the timer compare outputs */
    for (int pin = 1; pin <= 2; pin++)
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), pin), pin_hook,
                                (void *)(intptr_t)pin);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 7), pin_hook,
                            (void *)(intptr_t)(8 + 7));
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TIMER_GETIRQ('1'), TIMER_IRQ_OUT_COMP + 0),
                            pin_hook, (void *)(intptr_t)1);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TIMER_GETIRQ('1'), TIMER_IRQ_OUT_COMP + 1),
                            pin_hook, (void *)(intptr_t)2);

    /* UART0 <-> pty */
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~AVR_UART_FLAG_STDIO;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in_irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            xon_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            xoff_hook, NULL);

    /* stop button released (pin high) */
    btn_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2);
    drive_button_pin(1);

    adc0_irq = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0);
    if (adc_n)
        adc_mv = adc_pts[0].mv;
    avr_raise_irq(adc0_irq, adc_mv);
    if (arm_p)
        arm_update_adc(adc0_irq);

    pty_master = posix_openpt(O_RDWR | O_NOCTTY);
    if (pty_master < 0 || grantpt(pty_master) || unlockpt(pty_master)) {
        perror("fes_sim: pty");
        return 2;
    }
    const char *slave = ptsname(pty_master);
    pty_slave = open(slave, O_RDWR | O_NOCTTY); /* keep it open: no EIO when the host closes */
    struct termios tio;
    if (pty_slave >= 0 && tcgetattr(pty_slave, &tio) == 0) {
        cfmakeraw(&tio);
        cfsetispeed(&tio, B115200);
        cfsetospeed(&tio, B115200);
        tcsetattr(pty_slave, TCSANOW, &tio);
    }
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    printf("%s\n", slave);
    fflush(stdout);

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_sig;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGUSR1, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    const avr_cycle_count_t chunk = FREQ / 10000; /* 100 us of simulated time */
    uint64_t wall0 = now_ns();
    avr_cycle_count_t cyc0 = avr->cycle;
    int rc = 0;
    uint64_t last_flush = wall0;
    double arm_next_ms = 1.0;
    while (!g_quit) {
        avr_cycle_count_t until = avr->cycle + chunk;
        while (avr->cycle < until) {
            int st = avr_run(avr);
            if (st == cpu_Done || st == cpu_Crashed) {
                fprintf(stderr, "fes_sim: firmware %s at cycle %llu\n",
                        st == cpu_Done ? "stopped" : "crashed", (unsigned long long)avr->cycle);
                rc = 1;
                goto out;
            }
        }
        double sim_ms = t_us(avr->cycle) / 1000.0;

        if (g_button_req && !button_down) {
            g_button_req = 0;
            set_button(1);
            button_release_at = avr->cycle + (avr_cycle_count_t)(button_hold_ms * FREQ / 1000.0);
        }
        if (button_at_ms >= 0 && sim_ms >= button_at_ms) {
            button_at_ms = -1;
            set_button(1);
            button_release_at = avr->cycle + (avr_cycle_count_t)(button_hold_ms * FREQ / 1000.0);
        }
        if (button_down && avr->cycle >= button_release_at)
            set_button(0);
        if (arm_p) {
            while (arm_next_ms <= sim_ms) {
                arm_tick_1ms(adc0_irq, arm_next_ms);
                arm_next_ms += 1.0;
            }
        }
        while (adc_i + 1 < adc_n && adc_pts[adc_i + 1].t_ms <= sim_ms) {
            adc_i++;
            avr_raise_irq(adc0_irq, adc_pts[adc_i].mv);
        }

        service_pty();
        feed_uart();

        if (run_ms >= 0 && sim_ms >= run_ms)
            break;

        uint64_t wall = now_ns();
        if (!fast) {
            uint64_t sim_ns = (uint64_t)((double)(avr->cycle - cyc0) * 1e9 / (double)FREQ);
            uint64_t wall_el = wall - wall0;
            if (sim_ns > wall_el + 200000) { /* more than 0.2 ms ahead: wait */
                struct timespec d = {0, (long)(sim_ns - wall_el)};
                nanosleep(&d, NULL);
            } else if (wall_el > sim_ns + 20000000ull) {
                /* More than 20 ms behind (this process was descheduled): do not
                 * race to catch up, which would squeeze simulated time between
                 * host bytes and fake a silent host. Treat the stall as a pause. */
                wall0 += wall_el - sim_ns - 20000000ull;
            }
        }
        if (wall - last_flush > 50000000ull) {
            last_flush = wall;
            if (edges_f)
                fflush(edges_f);
            if (uart_f)
                fflush(uart_f);
            if (arm_f)
                fflush(arm_f);
        }
    }
out:
    service_pty();
    if (edges_f)
        fclose(edges_f);
    if (uart_f)
        fclose(uart_f);
    if (arm_f)
        fclose(arm_f);
    if (arm_p)
        fprintf(stderr, "fes_sim: arm %s: %lu pulses delivered, widest %.3f us, final angle %.2f deg\n",
                arm_p->name, arm_pulses, arm_peak_pw_us, arm_s.th * 180.0 / M_PI);
    fprintf(stderr, "fes_sim: exit at %.3f ms simulated\n", t_us(avr->cycle) / 1000.0);
    return rc;
}
