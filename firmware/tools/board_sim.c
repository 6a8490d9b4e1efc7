/*
 * board_sim: the sonar board without the hardware. Runs the firmware's own
 * conductor (sequencer, EZ0 conversion, spike filter, packet encoder) on a
 * simulated millisecond clock, with simulated EZ0 analog outputs fed from a CSV
 * of ranges or a scripted scene, and writes the packets to a pseudo-terminal.
 * The first line on stdout is the slave pty path; open it like a serial port.
 *
 *   board_sim --csv ranges.csv [--form extended|thesis] [--mode commanded|constant]
 *             [--speed 1.0] [--loop] [--corrupt-every N] [--seed S] [--tail-s 1.0]
 *   board_sim --scene box [--duration-s 10] ...
 *   board_sim --feed PATH [--tail-s 0] ...     (board in the loop)
 *
 * CSV: header `time_s,s0_m,s1_m,s2_m,s3_m,s4_m`; each row gives the true range of
 * every sonar from time_s on (held until the next row; the last row is held for
 * --tail-s). Empty or `nan` = nothing in range: the EZ0 then reports its maximum.
 * The simulated EZ0 quantises to whole inches (6..254), the ADC to counts.
 * --feed PATH: read rows `time_s,s0_m,...,s4_m` (same fields and rules as the CSV; the
 * header line is optional) from PATH, a FIFO or a file, as they arrive. The feed's time
 * drives the simulated clock: on each row the conductor is run from the last simulated
 * millisecond up to (not including) round(time_s * 1000) with the previous row's ranges
 * held, then the new ranges take effect. Before the first row nothing is in range. No
 * wall-clock pacing (--speed is ignored): the board keeps pace with whatever writes the
 * feed (robot-server --board-feed, in its accelerated time). EOF on the feed ends the
 * run (after --tail-s more simulated seconds, default 0 here). Times must increase.
 * The pty path is printed before PATH is opened, so a FIFO writer may start after it.
 * --speed: simulated seconds per wall second (0 = as fast as the reader reads).
 * --corrupt-every N: change one byte of every Nth packet (reader robustness tests).
 * Exit status 0 after streaming; 2 on bad arguments or input (message names the
 * file, line and field).
 */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "board_conductor.h"
#include "ez0.h"

#define MAX_ROWS 100000

typedef struct {
    double t_s;
    double range_m[BOARD_SONAR_COUNT];   /* NAN = no echo */
} Row;

typedef struct {
    Row *rows;
    size_t nrows;
    int scene_box;
    double duration_s;
    const BoardConfig *cfg;
    int master_fd;
    unsigned corrupt_every;
    uint64_t rng;
    unsigned long packets;
    double now_s;
    int feed;              /* --feed: ranges come from feed_row, not rows[] */
    int feed_have;         /* a feed row has arrived */
    Row feed_row;          /* latest feed row, held until the next */
} Sim;

static void die(const char *fmt, ...) __attribute__((format(printf, 1, 2), noreturn));
static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "board_sim: ");
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
    exit(2);
}

static uint64_t next_rand(Sim *s)
{
    /* xorshift64*, seeded from --seed */
    s->rng ^= s->rng >> 12;
    s->rng ^= s->rng << 25;
    s->rng ^= s->rng >> 27;
    return s->rng * 2685821657736338717ULL;
}

/* One data row `time_s,s0_m,...,s4_m` into *r; dies naming path, line and field.
 * prev: the row before (times must increase), or NULL. */
static void parse_row(const char *path, long ln, char *line, Row *r, const Row *prev)
{
    char *p = line;
    for (int col = 0; col <= (int)BOARD_SONAR_COUNT; col++) {
        static const char *const names[] = {"time_s", "s0_m", "s1_m", "s2_m", "s3_m", "s4_m"};
        char *end = strchr(p, ',');
        if (col < (int)BOARD_SONAR_COUNT && !end) die("%s line %ld: field %s: missing (6 fields needed)", path, ln, names[col + 1]);
        if (col == (int)BOARD_SONAR_COUNT && end) die("%s line %ld: more than 6 fields", path, ln);
        if (end) *end = '\0';
        double v;
        if (col > 0 && (*p == '\0' || strcmp(p, "nan") == 0 || strcmp(p, "NaN") == 0)) {
            v = NAN;
        } else {
            char *e;
            errno = 0;
            v = strtod(p, &e);
            if (e == p || *e != '\0' || errno != 0 || !isfinite(v))
                die("%s line %ld: field %s: '%s' is not a number", path, ln, names[col], p);
            if (v < 0.0) die("%s line %ld: field %s: must be >= 0, got %s", path, ln, names[col], p);
        }
        if (col == 0) {
            if (prev && v <= prev->t_s)
                die("%s line %ld: field time_s: times must increase", path, ln);
            r->t_s = v;
        } else {
            r->range_m[col - 1] = v;
        }
        if (end) p = end + 1;
    }
}

static void load_csv(Sim *s, const char *path)
{
    FILE *f = fopen(path, "r");
    if (!f) die("%s: cannot open: %s", path, strerror(errno));
    char line[1024];
    long ln = 0;
    static const char *const header = "time_s,s0_m,s1_m,s2_m,s3_m,s4_m";
    s->rows = calloc(MAX_ROWS, sizeof(Row));
    while (fgets(line, sizeof line, f)) {
        ln++;
        line[strcspn(line, "\r\n")] = '\0';
        if (ln == 1) {
            if (strcmp(line, header) != 0) die("%s line %ld: header must be '%s', got '%s'", path, ln, header, line);
            continue;
        }
        if (line[0] == '\0' || line[0] == '#') continue;
        if (s->nrows >= MAX_ROWS) die("%s line %ld: more than %d rows", path, ln, MAX_ROWS);
        parse_row(path, ln, line, &s->rows[s->nrows], s->nrows > 0 ? &s->rows[s->nrows - 1] : NULL);
        s->nrows++;
    }
    fclose(f);
    if (s->nrows == 0) die("%s: no data rows", path);
}

/* Scripted scene: robot at (1.5, 1.2) m in a 4 x 3 m room, turning at 0.5 rad/s;
 * sonars at bearings -90, -45, 0, 45, 90 deg. Range = distance to the first wall. */
static double box_range(double t_s, unsigned k)
{
    static const double bearing_deg[BOARD_SONAR_COUNT] = {-90.0, -45.0, 0.0, 45.0, 90.0};
    double a = 0.5 * t_s + bearing_deg[k] * M_PI / 180.0;
    double x = 1.5, y = 1.2, dx = cos(a), dy = sin(a), best = INFINITY;
    if (dx > 1e-12) best = fmin(best, (4.0 - x) / dx);
    if (dx < -1e-12) best = fmin(best, -x / dx);
    if (dy > 1e-12) best = fmin(best, (3.0 - y) / dy);
    if (dy < -1e-12) best = fmin(best, -y / dy);
    return best;
}

static double true_range(const Sim *s, unsigned k)
{
    if (s->scene_box) return box_range(s->now_s, k);
    if (s->feed) return s->feed_have ? s->feed_row.range_m[k] : NAN;
    size_t i = 0;
    while (i + 1 < s->nrows && s->rows[i + 1].t_s <= s->now_s) i++;
    if (s->now_s < s->rows[0].t_s) return NAN;
    return s->rows[i].range_m[k];
}

/* Simulated EZ0 + ADC: whole inches in [6, 254] (no echo -> 254), then counts. */
static int sim_adc_read(void *ctx, uint8_t adc, uint8_t channel, uint16_t *counts)
{
    Sim *s = ctx;
    for (unsigned k = 0; k < BOARD_SONAR_COUNT; k++) {
        const AdcInput *in = &s->cfg->sonar_input[k];
        if (in->adc != adc || in->channel != channel) continue;
        double r = true_range(s, k);
        long inches = isnan(r) ? 254 : lround(r / 0.0254);
        if (inches < 6) inches = 6;
        if (inches > 254) inches = 254;
        const Ez0Calibration *cal = &s->cfg->sonar_cal[k];
        *counts = Ez0_InchesToCounts((uint16_t)inches, cal->vref_mv, cal->vcc_mv);
        return 0;
    }
    *counts = 512u;   /* accelerometer at rest: zero g */
    return 0;
}

static void sim_set_strobe(void *ctx, StrobeLevel level) { (void)ctx; (void)level; }
static void sim_set_supplies(void *ctx, uint8_t mask) { (void)ctx; (void)mask; }

static bool sim_robot_write(void *ctx, const uint8_t *data, size_t len)
{
    Sim *s = ctx;
    uint8_t buf[PACKET_MAX_BYTES];
    if (len > sizeof buf) return false;
    memcpy(buf, data, len);
    s->packets++;
    if (s->corrupt_every > 0 && s->packets % s->corrupt_every == 0) {
        size_t at = (size_t)(next_rand(s) % len);
        buf[at] = (uint8_t)(buf[at] ^ (uint8_t)(1u + next_rand(s) % 255u));
    }
    size_t done = 0;
    while (done < len) {
        ssize_t n = write(s->master_fd, buf + done, len - done);
        if (n < 0) {
            if (errno == EINTR) continue;
            return false;
        }
        done += (size_t)n;
    }
    return true;
}

static void sleep_until(const struct timespec *start, double wall_s)
{
    struct timespec t = *start;
    t.tv_sec += (time_t)wall_s;
    t.tv_nsec += (long)((wall_s - floor(wall_s)) * 1e9);
    if (t.tv_nsec >= 1000000000L) { t.tv_sec++; t.tv_nsec -= 1000000000L; }
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL) == EINTR) {}
}

/* --feed: the feed's time_s drives the simulated millisecond clock (see the header). */
static void run_feed(Sim *s, const BoardConfig *cfg, const BoardPorts *ports, const char *path,
                     double tail_s)
{
    BoardConductor bc;
    if (!BoardConductor_Init(&bc, cfg, ports, 0u)) die("bad board configuration");
    FILE *f = fopen(path, "r");   /* a FIFO: blocks until the writer opens it */
    if (!f) die("%s: cannot open: %s", path, strerror(errno));
    static const char *const header = "time_s,s0_m,s1_m,s2_m,s3_m,s4_m";
    char line[1024];
    long ln = 0;
    uint32_t next_ms = 0;   /* the first millisecond not yet run */
    Row prev = {0};
    int have_prev = 0;
    unsigned long rows = 0;
    while (fgets(line, sizeof line, f)) {
        ln++;
        if (strchr(line, '\n') == NULL && !feof(f)) die("%s line %ld: longer than %zu bytes", path, ln, sizeof line - 2);
        line[strcspn(line, "\r\n")] = '\0';
        if (line[0] == '\0' || line[0] == '#') continue;
        if (ln == 1 && strcmp(line, header) == 0) continue;
        Row r;
        parse_row(path, ln, line, &r, have_prev ? &prev : NULL);
        if (r.t_s > 4.0e6) die("%s line %ld: field time_s: %g s is beyond the 32-bit ms clock", path, ln, r.t_s);
        uint32_t until_ms = (uint32_t)llround(r.t_s * 1000.0);
        for (; next_ms < until_ms; next_ms++) {
            s->now_s = next_ms / 1000.0;
            BoardConductor_Run(&bc, next_ms);
        }
        s->feed_row = r;
        s->feed_have = 1;
        prev = r;
        have_prev = 1;
        rows++;
    }
    if (ferror(f)) die("%s: read error: %s", path, strerror(errno));
    fclose(f);
    uint32_t end_ms = next_ms + (uint32_t)llround(tail_s * 1000.0);
    for (; next_ms <= end_ms; next_ms++) {
        s->now_s = next_ms / 1000.0;
        BoardConductor_Run(&bc, next_ms);
    }
    fprintf(stderr, "board_sim: feed %s: %lu rows, clock ended at %.3f s\n", path, rows, s->now_s);
}

int main(int argc, char **argv)
{
    Sim s = {0};
    const char *csv = NULL, *feed = NULL;
    int tail_given = 0;
    double speed = 1.0, tail_s = 1.0, drain_timeout_s = 5.0;
    int loop = 0;
    BoardConfig cfg = g_board_config_default;
    s.duration_s = 10.0;
    s.rng = 0x9E3779B97F4A7C15ULL;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--loop")) { loop = 1; continue; }
        if (!v) die("argument %s needs a value", a);
        i++;
        if (!strcmp(a, "--csv")) csv = v;
        else if (!strcmp(a, "--feed")) feed = v;
        else if (!strcmp(a, "--scene")) {
            if (strcmp(v, "box") != 0) die("--scene %s: unknown scene (known: box)", v);
            s.scene_box = 1;
        } else if (!strcmp(a, "--form")) {
            if (!strcmp(v, "extended")) cfg.packet_form = PACKET_FORM_EXTENDED;
            else if (!strcmp(v, "thesis")) cfg.packet_form = PACKET_FORM_THESIS;
            else die("--form %s: must be extended or thesis", v);
        } else if (!strcmp(a, "--mode")) {
            if (!strcmp(v, "commanded")) cfg.sequencer.mode = SEQ_MODE_COMMANDED;
            else if (!strcmp(v, "constant")) cfg.sequencer.mode = SEQ_MODE_CONSTANT;
            else die("--mode %s: must be commanded or constant", v);
        } else if (!strcmp(a, "--speed")) speed = atof(v);
        else if (!strcmp(a, "--tail-s")) { tail_s = atof(v); tail_given = 1; }
        else if (!strcmp(a, "--duration-s")) s.duration_s = atof(v);
        else if (!strcmp(a, "--drain-timeout-s")) drain_timeout_s = atof(v);
        else if (!strcmp(a, "--corrupt-every")) s.corrupt_every = (unsigned)strtoul(v, NULL, 10);
        else if (!strcmp(a, "--seed")) s.rng = strtoull(v, NULL, 10) * 2654435761ULL + 1ULL;
        else die("unknown argument %s", a);
    }
    if ((csv != NULL) + (feed != NULL) + s.scene_box != 1)
        die("give exactly one of --csv FILE, --feed PATH or --scene box");
    if (feed && loop) die("--loop cannot be used with --feed");
    if (feed && !tail_given) tail_s = 0.0;
    if (tail_s < 0.0) die("--tail-s must be >= 0");
    if (speed < 0.0) die("--speed must be >= 0");
    if (csv) {
        load_csv(&s, csv);
        s.duration_s = s.rows[s.nrows - 1].t_s + tail_s;
    }
    s.cfg = &cfg;

    int master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0) {
        perror("board_sim: posix_openpt");
        return 1;
    }
    const char *slave_path = ptsname(master);
    /* Hold the slave open and raw: no CR->LF translation or echo on the line, and
     * bytes written before a reader opens it are kept, not lost in a hang-up. */
    int slave = open(slave_path, O_RDWR | O_NOCTTY);
    struct termios tio;
    if (slave < 0 || tcgetattr(slave, &tio) != 0) {
        perror("board_sim: slave pty");
        return 1;
    }
    cfmakeraw(&tio);
    cfsetispeed(&tio, B9600);
    cfsetospeed(&tio, B9600);
    tcsetattr(slave, TCSANOW, &tio);
    s.master_fd = master;
    printf("%s\n", slave_path);
    fflush(stdout);

    BoardPorts ports = {sim_adc_read, sim_set_strobe, sim_set_supplies, sim_robot_write, NULL, &s};
    if (feed) {
        s.feed = 1;
        run_feed(&s, &cfg, &ports, feed, tail_s);
    } else do {
        BoardConductor bc;
        if (!BoardConductor_Init(&bc, &cfg, &ports, 0u)) {
            fprintf(stderr, "board_sim: bad board configuration\n");
            return 2;
        }
        struct timespec start;
        clock_gettime(CLOCK_MONOTONIC, &start);
        uint32_t end_ms = (uint32_t)llround(s.duration_s * 1000.0);
        for (uint32_t t = 0; t <= end_ms; t++) {
            s.now_s = t / 1000.0;
            if (speed > 0.0 && t % 10u == 0u) sleep_until(&start, s.now_s / speed);
            BoardConductor_Run(&bc, t);
        }
    } while (loop);

    /* Wait until the reader has taken everything (or give up), then hang up. The pty
     * moves written bytes to the slave's input queue asynchronously, so an empty
     * queue only counts once it has stayed empty for 200 ms. */
    struct timespec start;
    clock_gettime(CLOCK_MONOTONIC, &start);
    int empty_polls = 0;
    for (int i = 0; i < (int)(drain_timeout_s * 100.0) && empty_polls < 20; i++) {
        int pending = 0;
        if (ioctl(slave, FIONREAD, &pending) != 0) break;
        empty_polls = pending == 0 ? empty_polls + 1 : 0;
        sleep_until(&start, (i + 1) * 0.01);
    }
    fprintf(stderr, "board_sim: %lu packets\n", s.packets);
    close(slave);
    close(master);
    free(s.rows);
    return 0;
}
