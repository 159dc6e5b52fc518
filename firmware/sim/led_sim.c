/* simavr harness for the LED firmware: the firmware ELF runs on an emulated ATmega328P at
 * 16 MHz, its UART is bridged to a pty that the host driver opens with pyserial exactly like the
 * real Arduino, and the WS2812 data pin is recorded with cycle time stamps.
 *
 * Why an own pty bridge instead of simavr's uart_pty part:
 *  - uart_pty feeds bytes as fast as simavr's 64-byte input FIFO takes them and pauses the host
 *    when it is full (XON/XOFF). A real ATmega328P receives one byte per frame time on the wire
 *    and holds only what its receive register holds; a byte that completes while the register is
 *    still full is lost. This bridge delivers each host byte at the cycle its stop bit completes
 *    (back to back at the configured baud rate) and flags every byte real hardware would have
 *    lost: register still full (--rx-depth bytes unread), receiver off, or arriving while the LED
 *    data is being clocked out with interrupts off.
 *  - uart_pty always creates the fixed link /tmp/simavr-uart0; this bridge creates the link the
 *    caller names, so parallel runs do not collide.
 *  - Opening the pty resets the emulated UNO, like the DTR auto-reset of the real board (every
 *    open, watched with inotify), and holds it for --boot-delay-ms of wall time as the
 *    bootloader would, so that pyserial's input flush at the end of open() cannot eat the banner.
 *
 * --corrupt-every N models line noise: bit 4 of every Nth host byte is flipped on the wire.
 * LED_SIM_TRACE=1 in the environment logs every delivered byte to the events file.
 * --ring-head ADDR --ring-tail ADDR (data-space addresses of the firmware's rx_head and rx_tail)
 * measures the firmware's receive ring: the summary's ring_peak is the most bytes it held
 * (the new byte included) when a host byte arrived, out of 255.
 *
 * Outputs:
 *  --edges FILE   little-endian uint64 records: (cycle << 1) | level of the LED pin (PD6)
 *  --events FILE  one JSON object per line: ready, open, close, reset, lost, summary
 *
 * Time is emulated cycles. With --host-wait-ms N the emulation pauses (up to N ms of wall time)
 * after each complete reply packet until the host answers, so the figures do not depend on how
 * fast the host machine runs the Python side; --host-latency-us then models the host's and the
 * USB bridge's turnaround in emulated time.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/inotify.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_interrupts.h>
#include <sim_io.h>
#include <sim_regbit.h>

/* the accessors of simavr's UART input FIFO (the header only declares the type) */
DEFINE_FIFO(uint16_t, uart_fifo);

/* ATmega328P data-space addresses */
#define R_UCSR0A 0xC0
#define R_UCSR0B 0xC1
#define R_UCSR0C 0xC2
#define R_UBRR0L 0xC4
#define R_UBRR0H 0xC5
#define R_UDR0 0xC6

#define HOST_QUEUE (1u << 16)
#define EDGE_BUF 8192
#define LED_PIN 6
/* The LED output is "in progress" while pin edges are closer than this (a bit is 20 cycles). */
#define OUTPUT_GAP_CYCLES 64

static avr_t *avr;
static avr_uart_t *uart;
static avr_io_read_t udr_read_orig;
static void *udr_read_param;

static int master = -1;
static int inotify_fd = -1;
static char slave_name[128];
static const char *link_path;
static int connected;
static int hup_grace;
static volatile sig_atomic_t stop;

static uint8_t hostq[HOST_QUEUE];
static uint32_t hq_head, hq_tail;
static avr_cycle_count_t next_arrival; /* cycle at which the last queued byte completes */
static int delivering;

static uint8_t outq[4096];
static uint32_t oq_len;

static uint64_t edgebuf[EDGE_BUF];
static int edge_n;
static FILE *edges_f;
static FILE *events_f;
static avr_cycle_count_t last_edge = 0;
static int have_edge;

static int rx_depth = 1;
static long host_wait_ms;
static long boot_delay_ms = 100;
static unsigned long long corrupt_every; /* line noise: flip a bit in every Nth host byte */
static unsigned long long n_delivered_total, n_corrupted;
static long host_latency_us;
static unsigned long long max_cycles;
static int awaiting_host;
static int break_chunk;
static avr_cycle_count_t reply_end; /* cycle the last reply's delimiter is out on the wire */
static long ring_head_addr = -1, ring_tail_addr = -1;
static unsigned ring_peak;

static unsigned long long n_injected, n_read, n_lost, n_lost_full, n_lost_rx_off,
    n_lost_output, n_bytes_in, n_bytes_out, n_resets, n_edges;

static void on_signal(int sig)
{
    (void)sig;
    stop = 1;
}

static void event(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void event(const char *fmt, ...)
{
    if (!events_f)
        return;
    va_list ap;
    va_start(ap, fmt);
    vfprintf(events_f, fmt, ap);
    va_end(ap);
    fputc('\n', events_f);
    fflush(events_f);
}

static void flush_edges(void)
{
    if (edges_f && edge_n) {
        fwrite(edgebuf, sizeof edgebuf[0], edge_n, edges_f);
        fflush(edges_f);
    }
    edge_n = 0;
}

static void on_led_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (edge_n == EDGE_BUF)
        flush_edges();
    edgebuf[edge_n++] = ((uint64_t)avr->cycle << 1) | (value & 1);
    last_edge = avr->cycle;
    have_edge = 1;
    n_edges++;
}

/* Count the bytes the firmware takes out of the receive register. */
static uint8_t udr_read_wrap(struct avr_t *a, avr_io_addr_t addr, void *param)
{
    int had = !uart_fifo_isempty(&uart->input);
    uint8_t v = udr_read_orig(a, addr, param);
    if (had)
        n_read++;
    return v;
}

static avr_cycle_count_t cycles_per_byte(void);

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    n_bytes_out++;
    if (oq_len < sizeof outq)
        outq[oq_len++] = (uint8_t)value;
    if ((value & 0xFF) == 0) {
        awaiting_host = 1;
        break_chunk = 1; /* pause right here if we wait for the host */
        reply_end = avr->cycle + cycles_per_byte();
        flush_edges();
    }
}

/* Bit time and frame length as the firmware configured them (8N1 = 10 bits). */
static avr_cycle_count_t cycles_per_byte(void)
{
    uint8_t a = avr->data[R_UCSR0A], b = avr->data[R_UCSR0B], c = avr->data[R_UCSR0C];
    uint32_t ubrr = avr->data[R_UBRR0L] | ((avr->data[R_UBRR0H] & 0x0F) << 8);
    uint32_t per_bit = (ubrr + 1) * ((a & (1 << 1)) ? 8 : 16);
    static const int databits[8] = {5, 6, 7, 8, 8, 8, 8, 9};
    int db = databits[((c >> 1) & 3) | ((b & (1 << 2)) ? 4 : 0)];
    int parity = (c & (3 << 4)) ? 1 : 0;
    int stopbits = (c & (1 << 3)) ? 2 : 1;
    return per_bit * (1 + db + parity + stopbits);
}

static avr_cycle_count_t deliver(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)param;
    (void)a;
    if (hq_head == hq_tail) {
        delivering = 0;
        return 0;
    }
    uint8_t byte = hostq[hq_tail % HOST_QUEUE];
    hq_tail++;
    n_delivered_total++;
    if (corrupt_every && n_delivered_total % corrupt_every == 0) {
        byte ^= 0x10;
        n_corrupted++;
    }
    int rxen = avr->data[R_UCSR0B] & (1 << 4);
    unsigned long long unread = uart_fifo_get_read_size(&uart->input);
    int in_output = have_edge && (avr->cycle - last_edge) < OUTPUT_GAP_CYCLES;
    const char *why = NULL;
    if (!rxen) {
        why = "receiver off";
        n_lost_rx_off++;
    } else if (unread >= (unsigned long long)rx_depth) {
        why = in_output ? "register full during LED output" : "register full";
        n_lost_full++;
    }
    if (getenv("LED_SIM_TRACE"))
        event("{\"event\":\"deliver\",\"cycle\":%llu,\"byte\":%u,\"unread\":%llu,\"in_output\":%d,\"last_edge\":%llu}",
              (unsigned long long)when, byte, unread, in_output, (unsigned long long)last_edge);
    if (in_output)
        n_lost_output++;
    if (why) {
        n_lost++;
        if (rxen)
            avr_regbit_setto(avr, uart->dor, 1);
        event("{\"event\":\"lost\",\"cycle\":%llu,\"byte\":%u,\"why\":\"%s\"}",
              (unsigned long long)when, byte, why);
    } else {
        if (in_output)
            event("{\"event\":\"lost\",\"cycle\":%llu,\"byte\":%u,\"why\":\"during LED output\"}",
                  (unsigned long long)when, byte);
        if (ring_head_addr >= 0 && ring_tail_addr >= 0) {
            /* bytes waiting in the ring, plus this one once the RX interrupt has stored it */
            unsigned fill = (uint8_t)(avr->data[ring_head_addr] - avr->data[ring_tail_addr]) + 1u;
            if (fill > ring_peak)
                ring_peak = fill;
        }
        avr_raise_irq(uart->io.irq + UART_IRQ_INPUT, byte);
        n_injected++;
        /* simavr would raise RXC one more byte time later; the stop bit is in now */
        avr_raise_interrupt(avr, &uart->rxc);
    }
    if (hq_head == hq_tail) {
        delivering = 0;
        return 0;
    }
    next_arrival = when + cycles_per_byte();
    return next_arrival;
}

/* not_before: the host cannot answer before it has the reply (plus its turnaround). */
static void queue_host_bytes(const uint8_t *buf, ssize_t n, avr_cycle_count_t not_before)
{
    avr_cycle_count_t cpb = cycles_per_byte();
    for (ssize_t i = 0; i < n; i++) {
        if (hq_head - hq_tail >= HOST_QUEUE) {
            n_lost++;
            event("{\"event\":\"lost\",\"cycle\":%llu,\"byte\":%u,\"why\":\"harness queue full\"}",
                  (unsigned long long)avr->cycle, buf[i]);
            continue;
        }
        hostq[hq_head % HOST_QUEUE] = buf[i];
        hq_head++;
    }
    n_bytes_in += (unsigned long long)n;
    if (!delivering && hq_head != hq_tail) {
        /* the bridge starts the first byte now; it completes one frame time later */
        avr_cycle_count_t start = avr->cycle > not_before ? avr->cycle : not_before;
        avr_cycle_count_t first = start + cpb;
        if (next_arrival + cpb > first)
            first = next_arrival + cpb;
        next_arrival = first;
        delivering = 1;
        avr_cycle_timer_register(avr, first - avr->cycle, deliver, NULL);
    }
}

static void reset_avr(const char *why)
{
    avr_reset(avr);
    hq_head = hq_tail = 0;
    delivering = 0;
    n_injected = n_read = 0;
    next_arrival = avr->cycle;
    awaiting_host = 0;
    n_resets++;
    event("{\"event\":\"reset\",\"cycle\":%llu,\"why\":\"%s\"}", (unsigned long long)avr->cycle, why);
}

static int make_pty(void)
{
    master = posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (master < 0 || grantpt(master) || unlockpt(master))
        return -1;
    if (ptsname_r(master, slave_name, sizeof slave_name))
        return -1;
    int s = open(slave_name, O_RDWR | O_NOCTTY);
    if (s < 0)
        return -1;
    struct termios t;
    tcgetattr(s, &t);
    cfmakeraw(&t);
    tcsetattr(s, TCSANOW, &t);
    close(s);
    /* Every open of the slave resets the UNO, even a close and reopen quicker than a poll of
     * the master would notice: watch the device node for opens. */
    inotify_fd = inotify_init1(IN_NONBLOCK | IN_CLOEXEC);
    if (inotify_fd < 0 || inotify_add_watch(inotify_fd, slave_name, IN_OPEN) < 0)
        return -1;
    if (link_path) {
        unlink(link_path);
        if (symlink(slave_name, link_path))
            return -1;
    }
    return 0;
}

/* Move bytes between the pty and the emulated UART; timeout_ms > 0 waits for the host. */
static void service_pty(int timeout_ms)
{
    struct pollfd p = {.fd = master, .events = POLLIN | (oq_len ? POLLOUT : 0)};
    int r = poll(&p, 1, timeout_ms);
    if (r < 0)
        return;
    int now_connected = !(p.revents & POLLHUP);
    int opened = 0;
    char evbuf[1024] __attribute__((aligned(8)));
    ssize_t len;
    while ((len = read(inotify_fd, evbuf, sizeof evbuf)) > 0) {
        for (char *e = evbuf; e < evbuf + len;) {
            struct inotify_event *ie = (struct inotify_event *)e;
            if (ie->mask & IN_OPEN)
                opened = 1;
            e += sizeof *ie + ie->len;
        }
    }
    /* Resets follow the opens inotify reports (exactly one per open); POLLHUP only says
     * whether a host has the port open, to drop output nobody reads. */
    if (hup_grace)
        hup_grace--;
    if (opened) {
        connected = 1;
        hup_grace = 100; /* the open may not have cleared POLLHUP yet */
        event("{\"event\":\"open\",\"cycle\":%llu}", (unsigned long long)avr->cycle);
        reset_avr("port opened (DTR auto-reset)");
        /* The real board sits in its bootloader for about a second after the reset; pyserial
         * flushes its input at the end of open(), so a banner sent at once could be flushed.
         * Hold the emulated board (wall time only) until the host has finished opening. */
        usleep((useconds_t)boot_delay_ms * 1000);
        tcflush(master, TCOFLUSH);
        oq_len = 0;
        return;
    }
    if (now_connected != connected && !hup_grace) {
        connected = now_connected;
        if (!connected)
            event("{\"event\":\"close\",\"cycle\":%llu}", (unsigned long long)avr->cycle);
    }
    if (!connected) {
        oq_len = 0; /* nobody listens: the bridge drops it */
        return;
    }
    if (oq_len) {
        ssize_t w = write(master, outq, oq_len);
        if (w > 0) {
            memmove(outq, outq + w, oq_len - (uint32_t)w);
            oq_len -= (uint32_t)w;
        }
    }
    if (p.revents & POLLIN) {
        uint8_t buf[4096];
        ssize_t n = read(master, buf, sizeof buf);
        if (n > 0) {
            avr_cycle_count_t not_before = 0;
            if (awaiting_host && host_wait_ms > 0)
                not_before = reply_end + (avr_cycle_count_t)host_latency_us * 16;
            queue_host_bytes(buf, n, not_before);
            awaiting_host = 0;
        }
    }
}

static void usage(void)
{
    fprintf(stderr,
            "usage: led_sim --elf FW.elf --pty-link PATH [--edges FILE] [--events FILE]\n"
            "               [--rx-depth N] [--host-wait-ms N] [--host-latency-us N]\n"
            "               [--boot-delay-ms N] [--corrupt-every N] [--max-cycles N]\n"
            "               [--ring-head ADDR --ring-tail ADDR]\n");
    exit(2);
}

int main(int argc, char **argv)
{
    const char *elf = NULL, *edges = NULL, *events = NULL;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!v)
            usage();
        if (!strcmp(a, "--elf"))
            elf = v;
        else if (!strcmp(a, "--pty-link"))
            link_path = v;
        else if (!strcmp(a, "--edges"))
            edges = v;
        else if (!strcmp(a, "--events"))
            events = v;
        else if (!strcmp(a, "--rx-depth"))
            rx_depth = atoi(v);
        else if (!strcmp(a, "--host-wait-ms"))
            host_wait_ms = atol(v);
        else if (!strcmp(a, "--corrupt-every"))
            corrupt_every = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--boot-delay-ms"))
            boot_delay_ms = atol(v);
        else if (!strcmp(a, "--host-latency-us"))
            host_latency_us = atol(v);
        else if (!strcmp(a, "--max-cycles"))
            max_cycles = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--ring-head"))
            ring_head_addr = strtol(v, NULL, 0);
        else if (!strcmp(a, "--ring-tail"))
            ring_tail_addr = strtol(v, NULL, 0);
        else
            usage();
        i++;
    }
    if (!elf || !link_path || rx_depth < 1)
        usage();
    if (edges && !(edges_f = fopen(edges, "wb"))) {
        perror(edges);
        return 1;
    }
    if (events && !(events_f = fopen(events, "w"))) {
        perror(events);
        return 1;
    }

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw)) {
        fprintf(stderr, "led_sim: cannot read firmware %s\n", elf);
        return 1;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) {
        fprintf(stderr, "led_sim: simavr has no atmega328p core\n");
        return 1;
    }
    avr_init(avr);
    avr->log = LOG_ERROR;
    fw.frequency = 16000000;
    strcpy(fw.mmcu, "atmega328p");
    avr_load_firmware(avr, &fw);
    avr->frequency = 16000000;

    uint32_t flags = 0; /* no console echo, no usleep() on status polls */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_io_addr_t udr = AVR_DATA_TO_IO(R_UDR0);
    uart = (avr_uart_t *)avr->io[udr].r.param;
    udr_read_orig = avr->io[udr].r.c;
    udr_read_param = avr->io[udr].r.param;
    if (!uart || !udr_read_orig) {
        fprintf(stderr, "led_sim: UART0 not found in the core\n");
        return 1;
    }
    avr->io[udr].r.c = udr_read_wrap;

    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), LED_PIN),
                            on_led_pin, NULL);

    if (make_pty()) {
        perror("led_sim: pty");
        return 1;
    }
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);
    event("{\"event\":\"ready\",\"pty\":\"%s\",\"link\":\"%s\",\"rx_depth\":%d}", slave_name,
          link_path, rx_depth);
    printf("PTY %s\n", slave_name);
    fflush(stdout);

    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    int state = cpu_Running;
    while (!stop && state != cpu_Done && state != cpu_Crashed) {
        break_chunk = 0;
        for (int i = 0; i < 4000 && !break_chunk && state != cpu_Done && state != cpu_Crashed;
             i++)
            state = avr_run(avr);
        int wait = 0;
        if (awaiting_host && connected && host_wait_ms > 0 && hq_head == hq_tail) {
            if (oq_len)
                service_pty(0);
            wait = (int)host_wait_ms;
        }
        /* a frame is complete once the line has been low for the latch time: let readers see it */
        if (edge_n && avr->cycle - last_edge > 4480)
            flush_edges();
        service_pty(wait);
        if (wait)
            awaiting_host = 0;
        if (max_cycles && avr->cycle >= max_cycles)
            break;
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    flush_edges();
    double wall = (double)(t1.tv_sec - t0.tv_sec) + (double)(t1.tv_nsec - t0.tv_nsec) * 1e-9;
    event("{\"event\":\"summary\",\"cycles\":%llu,\"wall_s\":%.3f,\"bytes_in\":%llu,"
          "\"bytes_out\":%llu,\"delivered\":%llu,\"lost\":%llu,\"lost_register_full\":%llu,"
          "\"lost_receiver_off\":%llu,\"arrived_during_output\":%llu,\"resets\":%llu,"
          "\"edges\":%llu,\"corrupted\":%llu,\"ring_peak\":%d,\"state\":%d}",
          (unsigned long long)avr->cycle, wall, n_bytes_in, n_bytes_out, n_injected, n_lost,
          n_lost_full, n_lost_rx_off, n_lost_output, n_resets, n_edges, n_corrupted,
          ring_head_addr >= 0 ? (int)ring_peak : -1, state);
    if (link_path)
        unlink(link_path);
    if (edges_f)
        fclose(edges_f);
    if (events_f)
        fclose(events_f);
    return state == cpu_Crashed ? 3 : 0;
}
