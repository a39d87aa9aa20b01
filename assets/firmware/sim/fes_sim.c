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
 *   --adc-file FILE with lines "t_ms mv" (piecewise constant, sorted).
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

static void pin_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    int pin = (int)(intptr_t)param;
    int level = (value & 0xff) ? 1 : 0;
    if (levels[pin] == level)
        return;
    levels[pin] = level;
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
        }
    }
out:
    service_pty();
    if (edges_f)
        fclose(edges_f);
    if (uart_f)
        fclose(uart_f);
    fprintf(stderr, "fes_sim: exit at %.3f ms simulated\n", t_us(avr->cycle) / 1000.0);
    return rc;
}
