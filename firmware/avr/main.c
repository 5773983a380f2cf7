/* Valve board firmware, ATmega328P at 16 MHz (Arduino Uno).
 *
 * Thin hardware layer around core/device.c: UART receive/transmit rings driven by interrupts,
 * a 1 kHz Timer1 tick, valves on D2..D9 written as whole port bytes from the core's shadow
 * mask, status LED on D13, hardware watchdog kicked once per main-loop pass. The core holds
 * the replies; the transmit ring only bridges them to the UART interrupt. Received bytes wait
 * in their ring while the core is not ready (its reply queue is full). */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "../core/device.h"

/* D2..D7 = PD2..PD7 carry channels 0..5; D8, D9 = PB0, PB1 carry channels 6, 7; D13 = PB5. */
#define VALVES_D 0xFCu
#define VALVES_B 0x03u
#define LED_B 0x20u

#define RX_RING 64u /* powers of two */
#define TX_RING 32u

uint8_t mcusr_at_boot __attribute__((section(".noinit")));

static volatile uint8_t rx_buf[RX_RING];
static volatile uint8_t rx_head, rx_tail, rx_lost;
static volatile uint8_t tx_buf[TX_RING];
static volatile uint8_t tx_head, tx_tail;
static volatile uint32_t ticks_ms;
static tp_device_t dev;

/* Runs before .data and .bss are set up, first thing after reset: every valve pin driven low
 * (vented), then the watchdog a watchdog reset leaves running at 16 ms is stopped. When a
 * bootloader already cleared MCUSR, optiboot >= 6 hands its copy over in r2. */
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void)
{
    uint8_t r2;
    __asm__ __volatile__("mov %0, r2" : "=r"(r2));
    PORTD = 0;
    DDRD = VALVES_D;
    PORTB = 0;
    DDRB = VALVES_B | LED_B;
    mcusr_at_boot = MCUSR ? MCUSR : (uint8_t)(r2 & 0x0Fu);
    MCUSR = 0;
    wdt_disable();
}

/* Whole-byte writes from the shadow mask; the two ports change one cycle apart. */
static void drive_pins(uint8_t mask, uint8_t led)
{
    uint8_t d = (uint8_t)((PORTD & (uint8_t)~VALVES_D) | (uint8_t)(mask << 2));
    uint8_t b = (uint8_t)((PORTB & (uint8_t)~(VALVES_B | LED_B)) | (uint8_t)(mask >> 6) |
                          (led ? LED_B : 0u));
    PORTD = d;
    PORTB = b;
}

ISR(USART_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t byte = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1u) & (RX_RING - 1u));
    if (status & (1u << DOR0))
        rx_lost++;
    if (next == rx_tail) {
        rx_lost++;
        return;
    }
    rx_buf[rx_head] = byte;
    rx_head = next;
}

ISR(USART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~(1u << UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1u) & (TX_RING - 1u));
}

ISR(TIMER1_COMPA_vect)
{
    ticks_ms++;
}

static uint32_t millis(void)
{
    uint32_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        t = ticks_ms;
    }
    return t;
}

static uint8_t tx_ring_full(void)
{
    return (uint8_t)((tx_head + 1u) & (TX_RING - 1u)) == tx_tail;
}

/* Moves queued reply bytes from the core into the transmit ring. */
static void tx_pump(void)
{
    if (!tp_device_tx_pending(&dev) || tx_ring_full())
        return;
    do {
        tx_buf[tx_head] = tp_device_tx_pop(&dev);
        tx_head = (uint8_t)((tx_head + 1u) & (TX_RING - 1u));
    } while (tp_device_tx_pending(&dev) && !tx_ring_full());
    UCSR0B |= (uint8_t)(1u << UDRIE0);
}

static void uart_init(void)
{
    UBRR0 = 16; /* 115200 baud with U2X: 117647, +2.1 %, as the Uno's own bootloader uses */
    UCSR0A = (uint8_t)(1u << U2X0);
    UCSR0C = (uint8_t)((1u << UCSZ01) | (1u << UCSZ00)); /* 8N1 */
    UCSR0B = (uint8_t)((1u << RXCIE0) | (1u << RXEN0) | (1u << TXEN0));
}

static void tick_init(void)
{
    OCR1A = 249; /* 16 MHz / 64 / 250 = 1 kHz */
    TCCR1A = 0;
    TCCR1B = (uint8_t)((1u << WGM12) | (1u << CS11) | (1u << CS10));
    TIMSK1 = (uint8_t)(1u << OCIE1A);
}

/* WDT_TEST: every valve is vented, the ack (and any reply queued before it) goes out, then the
 * loop stops kicking the watchdog, which resets the chip; HELLO then reports cause "watchdog".
 * A full reply queue drains in 56 ms, well inside the 250 ms watchdog. */
static void stall_for_watchdog(void)
{
    while (tp_device_tx_pending(&dev) || tx_head != tx_tail || !(UCSR0A & (1u << UDRE0)))
        tx_pump();
    drive_pins(0, 1);
    cli();
    for (;;)
        ;
}

int main(void)
{
    uint8_t driven = 0xFF; /* forces the first write */
    uint8_t led = 0;

    tp_device_init(&dev, tp_reset_cause_from_mcusr(mcusr_at_boot), mcusr_at_boot);
    drive_pins(0, 0);
    uart_init();
    tick_init();
    wdt_enable(WDTO_250MS);
    sei();

    for (;;) {
        wdt_reset();
        uint32_t now = millis();
        while (rx_tail != rx_head) {
            tp_feed_t fed = tp_device_feed(&dev, rx_buf[rx_tail], now);
            if (fed == TP_FEED_BUSY)
                break; /* the byte waits in the ring until replies have left */
            rx_tail = (uint8_t)((rx_tail + 1u) & (RX_RING - 1u));
            if (fed != TP_FEED_REPLIED)
                continue;
            if (dev.mask != driven) { /* pins first, then the reply that reports them */
                driven = dev.mask;
                drive_pins(driven, led);
            }
            tx_pump();
            if (dev.stall_requested)
                stall_for_watchdog();
        }
        tx_pump();
        if (rx_lost) {
            uint8_t lost;
            ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
            {
                lost = rx_lost;
                rx_lost = 0;
            }
            tp_device_note_overrun(&dev, lost);
        }
        tp_device_tick(&dev, now);
        /* LED: blinks at 4 Hz while a fault is latched, else lit while any valve is open. */
        uint8_t want_led = dev.faults ? (uint8_t)((now >> 7) & 1u) : (uint8_t)(dev.mask != 0);
        if (dev.mask != driven || want_led != led) {
            driven = dev.mask;
            led = want_led;
            drive_pins(driven, led);
        }
        /* Idle until the next byte, tick or sent byte when there is nothing to do: no input the
         * core takes, no reply byte the ring takes. Every interrupt wakes the core. */
        cli();
        if ((rx_tail == rx_head || !tp_device_ready(&dev)) &&
            (!tp_device_tx_pending(&dev) || tx_ring_full())) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
