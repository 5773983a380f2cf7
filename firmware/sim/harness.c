/* truss-fw-sim: runs the real firmware ELF in simavr (ATmega328P, 16 MHz) in real time, with
 * its UART on a pseudo-terminal, and reports what the board's pins do.
 *
 * usage: truss-fw-sim FIRMWARE.elf
 *
 * stdout, one line each, flushed at once (the contract shared with the Python SIL emulator):
 *   /dev/pts/N                              first line: the pty to open at 115200 baud
 *   RESET t_us=<t> cause=<name>             the MCU came out of reset (power_on, watchdog, ...)
 *   PINS t_us=<t> mask=0x<hh>               valve pins changed; bit i = channel i = pin D(2+i)
 *   RXEND t_us=<t>                          the firmware read a 0x00 frame delimiter from UDR0
 * t is simulated microseconds since power-on, monotonic across resets. Anything simavr itself
 * prints goes to stderr.
 *
 * The UART bridge is this file's own (not simavr's uart_pty part): uart_pty prints to stdout,
 * makes a fixed /tmp symlink and, in simavr 1.6, raises IRQs from its own thread without a
 * lock. Here everything runs on one thread; bytes from the pty are handed to the UART by a
 * cycle timer, one per BYTE_CYCLES, so they arrive at a wire-like pace in simulated time. */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_interrupts.h"
#include "sim_io.h"
#include "sim_irq.h"

#define F_CPU 16000000ULL
/* simavr's UART model makes a received byte readable 11 bit times (93 us at 117647 baud)
 * after it is handed over, so bytes are handed over no faster than that: 1500 cycles =
 * 93.75 us per byte (a real 115200 wire carries one per 86.8 us). */
#define BYTE_CYCLES 1500u
#define REG_UDR0 0xC6u
#define REG_MCUSR 0x54u
#define REG_UCSR0B 0xC1u
#define BIT_RXEN0 4u
#define COALESCE_CYCLES 8u /* PORTD and PORTB writes one cycle apart -> one PINS line */
#define QUEUE 8192u

typedef struct {
    uint8_t buf[QUEUE];
    uint32_t head, tail; /* free-running indices */
} queue_t;

static int q_empty(const queue_t *q) { return q->head == q->tail; }
static uint32_t q_used(const queue_t *q) { return q->head - q->tail; }
static int q_push(queue_t *q, uint8_t b)
{
    if (q_used(q) >= QUEUE)
        return 0;
    q->buf[q->head++ % QUEUE] = b;
    return 1;
}
static uint8_t q_pop(queue_t *q) { return q->buf[q->tail++ % QUEUE]; }

static avr_t *avr;
static FILE *out;
static int pty_master = -1;
static queue_t from_host, to_host;
static avr_irq_t *uart_in;
static int inject_armed, uart_xoff;
static avr_io_read_t udr_read_orig;
static void *udr_read_param;
static uint64_t cycle_base; /* cycles before the last reset, when simavr restarts its count */
static uint8_t pin_mask, reported_mask;
static int emit_pending;
static uint64_t emit_cycle;
static int reset_seen;
static avr_cycle_count_t cycle_at_reset;
static volatile sig_atomic_t stop;

static uint64_t now_cycles(void) { return cycle_base + avr->cycle; }
static unsigned long long to_us(uint64_t cycles) { return cycles * 1000000ULL / F_CPU; }

static void emit(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void emit(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vfprintf(out, fmt, ap);
    va_end(ap);
    if (fflush(out) != 0)
        stop = 1; /* reader went away */
}

static void report_pins(uint64_t at)
{
    if (pin_mask != reported_mask) {
        reported_mask = pin_mask;
        emit("PINS t_us=%llu mask=0x%02x\n", to_us(at), reported_mask);
    }
}

static avr_cycle_count_t emit_timer(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a, (void)when, (void)param;
    emit_pending = 0;
    report_pins(emit_cycle);
    return 0;
}

static void on_pin(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    uint8_t bit = (uint8_t)(1u << (uintptr_t)param);
    uint8_t m = value ? (uint8_t)(pin_mask | bit) : (uint8_t)(pin_mask & ~bit);
    if (m == pin_mask)
        return;
    pin_mask = m;
    if (!emit_pending) {
        emit_pending = 1;
        emit_cycle = now_cycles();
        avr_cycle_timer_register(avr, COALESCE_CYCLES, emit_timer, NULL);
    }
}

static void on_uart_out(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    q_push(&to_host, (uint8_t)value); /* a full queue drops, like a UART nobody listens to */
}

static void on_xoff(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    uart_xoff = value != 0;
}

static void on_xon(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param, (void)value;
    uart_xoff = 0;
}

/* Wraps simavr's UDR0 read: the firmware's RX interrupt reading a 0x00 is the moment the
 * last byte of a frame has been received. */
static uint8_t udr_read(avr_t *a, avr_io_addr_t addr, void *param)
{
    (void)param;
    uint8_t v = udr_read_orig(a, addr, udr_read_param);
    if (v == 0 && (a->data[REG_UCSR0B] & (1u << BIT_RXEN0)))
        emit("RXEND t_us=%llu\n", to_us(now_cycles()));
    return v;
}

static avr_cycle_count_t inject_timer(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)param;
    if (q_empty(&from_host)) {
        inject_armed = 0;
        return 0;
    }
    if ((a->data[REG_UCSR0B] & (1u << BIT_RXEN0)) && !uart_xoff) {
        avr_raise_irq(uart_in, q_pop(&from_host));
    }
    return when + BYTE_CYCLES;
}

static void on_reset(avr_io_t *io)
{
    (void)io;
    reset_seen = 1;
    cycle_at_reset = avr->cycle;
    inject_armed = 0; /* avr_reset dropped every cycle timer */
    emit_pending = 0;
}

static avr_io_t reset_watch = {.kind = "truss-reset-watch", .reset = on_reset};

static const char *cause_name(uint8_t mcusr)
{
    if (mcusr & 0x08u)
        return "watchdog";
    if (mcusr & 0x04u)
        return "brown_out";
    if (mcusr & 0x02u)
        return "external";
    if (mcusr & 0x01u)
        return "power_on";
    return "unknown";
}

/* Called after avr_run returns, so every module has finished its reset (MCUSR is set). */
static void after_reset(void)
{
    uint64_t at = cycle_base + cycle_at_reset;
    if (avr->cycle < cycle_at_reset)
        cycle_base += cycle_at_reset; /* this simavr restarts its cycle count on reset */
    reset_seen = 0;
    emit("RESET t_us=%llu cause=%s\n", to_us(at), cause_name(avr->data[REG_MCUSR]));
    pin_mask = 0; /* pins float at reset; the driver board's gate pull-downs vent the valves */
    report_pins(at);
}

static void no_sleep(avr_t *a, avr_cycle_count_t howlong)
{
    (void)a, (void)howlong; /* pacing to the wall clock is done by the main loop */
}

static int open_pty(char *name, size_t cap, int *slave_keep)
{
    int m = posix_openpt(O_RDWR | O_NOCTTY);
    if (m < 0 || grantpt(m) || unlockpt(m) || ptsname_r(m, name, cap))
        return -1;
    /* Keep the slave open ourselves: the pty survives clients closing it, and raw mode set
     * here stops the line discipline from echoing or translating bytes before a client
     * configures the port. */
    int s = open(name, O_RDWR | O_NOCTTY);
    if (s < 0)
        return -1;
    struct termios tio;
    if (tcgetattr(s, &tio) == 0) {
        cfmakeraw(&tio);
        cfsetispeed(&tio, B115200);
        cfsetospeed(&tio, B115200);
        tcsetattr(s, TCSANOW, &tio);
    }
    fcntl(m, F_SETFL, fcntl(m, F_GETFL) | O_NONBLOCK);
    *slave_keep = s;
    return m;
}

static void pump_pty(void)
{
    uint8_t buf[512];
    uint32_t room = QUEUE - q_used(&from_host);
    if (room > sizeof buf)
        room = sizeof buf;
    ssize_t n = room ? read(pty_master, buf, room) : 0;
    for (ssize_t i = 0; i < n; i++)
        q_push(&from_host, buf[i]);
    if (!q_empty(&from_host) && !inject_armed) {
        inject_armed = 1;
        avr_cycle_timer_register(avr, 1, inject_timer, NULL);
    }
    while (!q_empty(&to_host)) {
        uint8_t chunk[512];
        uint32_t k = 0, tail = to_host.tail;
        while (k < sizeof chunk && tail != to_host.head)
            chunk[k++] = to_host.buf[tail++ % QUEUE];
        ssize_t w = write(pty_master, chunk, k);
        if (w <= 0)
            break; /* nobody reading and the pty buffer is full: try again later */
        to_host.tail += (uint32_t)w;
    }
}

static uint64_t wall_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ULL + (uint64_t)ts.tv_nsec;
}

static void on_signal(int sig)
{
    (void)sig;
    stop = 1;
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s FIRMWARE.elf\n", argv[0]);
        return 2;
    }
    /* Our report lines own the real stdout; simavr's own printf noise goes to stderr. */
    int fd = dup(STDOUT_FILENO);
    out = fd >= 0 ? fdopen(fd, "w") : NULL;
    if (!out || dup2(STDERR_FILENO, STDOUT_FILENO) < 0) {
        perror("truss-fw-sim: stdout");
        return 1;
    }
    signal(SIGPIPE, SIG_IGN);
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGHUP, on_signal);

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (access(argv[1], R_OK) != 0 || elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "truss-fw-sim: cannot read firmware ELF %s: %s\n", argv[1],
                strerror(errno));
        return 1;
    }
    strcpy(fw.mmcu, "atmega328p");
    fw.frequency = (uint32_t)F_CPU;
    avr = avr_make_mcu_by_name(fw.mmcu);
    if (!avr) {
        fprintf(stderr, "truss-fw-sim: simavr has no atmega328p core\n");
        return 1;
    }
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->frequency = (uint32_t)F_CPU;
    avr->sleep = no_sleep;
    avr->log = LOG_ERROR;

    char name[128];
    int slave_keep = -1;
    pty_master = open_pty(name, sizeof name, &slave_keep);
    if (pty_master < 0) {
        fprintf(stderr, "truss-fw-sim: cannot create a pty: %s\n", strerror(errno));
        return 1;
    }

    /* Stop simavr's UART from echoing our binary frames to its console. */
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POOL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            on_xoff, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            on_xon, NULL);
    udr_read_orig = avr->io[AVR_DATA_TO_IO(REG_UDR0)].r.c;
    udr_read_param = avr->io[AVR_DATA_TO_IO(REG_UDR0)].r.param;
    if (!uart_in || !udr_read_orig) {
        fprintf(stderr, "truss-fw-sim: simavr exposes no UART0 IRQs\n");
        return 1;
    }
    avr->io[AVR_DATA_TO_IO(REG_UDR0)].r.c = udr_read;
    for (uintptr_t ch = 0; ch < 8; ch++) {
        char port = ch < 6 ? 'D' : 'B';
        int pin = ch < 6 ? (int)ch + 2 : (int)ch - 6;
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), pin), on_pin,
                                (void *)ch);
    }
    avr_register_io(avr, &reset_watch);

    emit("%s\n", name);
    emit("RESET t_us=0 cause=%s\n", cause_name(avr->data[REG_MCUSR]));

    uint64_t start = wall_ns();
    while (!stop) {
        uint64_t until = now_cycles() + 1600; /* 100 us of simulated time per slice */
        while (now_cycles() < until && !stop) {
            int state = avr_run(avr);
            if (reset_seen)
                after_reset();
            if (state == cpu_Done || state == cpu_Crashed) {
                fprintf(stderr, "truss-fw-sim: MCU %s at t_us=%llu\n",
                        state == cpu_Done ? "stopped (sleep with interrupts off)" : "crashed",
                        to_us(now_cycles()));
                return 1;
            }
        }
        pump_pty();
        /* Real time: never run ahead of the wall clock by more than 0.2 ms. */
        uint64_t sim_ns = now_cycles() * 1000000000ULL / F_CPU;
        uint64_t wall = wall_ns() - start;
        if (sim_ns > wall + 200000ULL) {
            struct timespec ts = {(time_t)((sim_ns - wall) / 1000000000ULL),
                                  (long)((sim_ns - wall) % 1000000000ULL)};
            nanosleep(&ts, NULL);
        }
    }
    close(slave_keep);
    close(pty_master);
    return 0;
}
