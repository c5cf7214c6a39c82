/* A follower written as the lab's SMR programs are written, a strict reader of ulmsserver's
 * layout (docs/protocols.md): it asks `scanpush cmd='scanget pose'`, takes x, y, h from
 * `<pose name="robot"`, reads beam i from characters 4i..4i+3 right after the `<bin ...>`
 * tag's `>` (low byte, then high byte; 0x80 on the high byte marks a beam invalid), waits for
 * its odometry at (0, 0, 0), finds the robot ahead as the cluster of returns it tracks, and
 * sends `motorcmds` on every scan (10 Hz): a PI speed on the distance and a pure-pursuit
 * steer to the robot ahead. It ends once it has driven and then stood behind a standing
 * leader for 3 s. Robot address compiled in (-DROBOT_HOST, -DMRC_PORT, -DULMS_PORT).
 * Prints: "layout size S count N", "start x y h", "steps K seen M", "driven D", "end x y h". */
#include "smr_ulms.h"
#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#ifndef ROBOT_HOST
#error "compile with -DROBOT_HOST=\"a.b.c.d\" -DMRC_PORT=n -DULMS_PORT=n"
#endif

#define BEAMS 512
#define D0_M 0.385         /* LiDAR to the rear of the robot ahead, standing */
#define LIDAR_X_M 0.255    /* the LiDAR ahead of the wheel axle */
#define WHEEL_BASE_M 0.26
#define V_MAX_MPS 0.5
#define DT_S 0.1
#define GATE_M 0.3         /* the robot ahead moves less than this between scans */

/* The number in ` name="..."` of the tag starting at `tag`. */
static double attr(const char *tag, const char *name) {
    char key[32];
    snprintf(key, sizeof key, " %s=\"", name);
    const char *end = strchr(tag, '>');
    const char *p = strstr(tag, key);
    if (!p || (end && p > end)) { fprintf(stderr, "no %s in %.80s\n", name, tag); exit(2); }
    return atof(p + strlen(key));
}

static int hex(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    fprintf(stderr, "not a hex digit: %d\n", c);
    exit(2);
}

/* Beam ranges in m (-1: invalid or an error code) and the pose, from one scan. */
static void read_scan(const char *scan, double *range_m, double *x, double *y, double *h,
                      int *size) {
    const char *pose = strstr(scan, "<pose name=\"robot\"");
    if (!pose) { fprintf(stderr, "no <pose name=\"robot\"\n"); exit(2); }
    *x = attr(pose, "x");
    *y = attr(pose, "y");
    *h = attr(pose, "h");
    const char *bin = strstr(scan, "<bin ");
    if (!bin) { fprintf(stderr, "no <bin\n"); exit(2); }
    *size = (int)attr(bin, "size");
    const char *d = strchr(bin, '>') + 1;
    for (int i = 0; i < BEAMS; i++) {
        const char *q = d + 4 * i;
        int v = (hex(q[0]) << 4 | hex(q[1])) | (hex(q[2]) << 4 | hex(q[3])) << 8;
        range_m[i] = (v & 0x8000) || v < 20 ? -1.0 : v / 1000.0;
    }
}

/* The robot ahead: the cluster of returns within `half_deg` of straight ahead whose centre is
 * nearest `want` (laser frame), within GATE_M of it; returns 0 when there is none. */
static int find_ahead(const double *r, double half_deg, double want_x, double want_y, double *tx,
                      double *ty) {
    double best = GATE_M;
    int found = 0;
    int i = 0;
    while (i < BEAMS) {
        double a0 = (-90.0 + 0.36 * i) * M_PI / 180.0;
        if (r[i] < 0.1 || r[i] > 1.6 || fabs(a0) > half_deg * M_PI / 180.0) { i++; continue; }
        double sx = 0, sy = 0, fx = 0, fy = 0, lx = 0, ly = 0, prev = r[i];
        int n = 0;
        for (; i < BEAMS && r[i] > 0.1 && fabs(r[i] - prev) < 0.08; i++) {
            double a = (-90.0 + 0.36 * i) * M_PI / 180.0;
            double px = r[i] * cos(a), py = r[i] * sin(a);
            if (n == 0) { fx = px; fy = py; }
            lx = px; ly = py;
            sx += px; sy += py; prev = r[i]; n++;
        }
        double width = hypot(lx - fx, ly - fy);
        if (n >= 5 && width > 0.1 && width < 0.45) {
            double cx = sx / n, cy = sy / n, d = hypot(cx - want_x, cy - want_y);
            if (d < best) { best = d; *tx = cx; *ty = cy; found = 1; }
        }
    }
    return found;
}

int main(void) {
    int ulms = connect_to(ROBOT_HOST, ULMS_PORT);
    int mrc = connect_to(ROBOT_HOST, MRC_PORT);
    fcntl(mrc, F_SETFL, fcntl(mrc, F_GETFL) | O_NONBLOCK);
    send_line(ulms, "scanpush cmd='scanget pose'\n");
    double range_m[BEAMS], x, y, h;
    int size;
    /* Wait for the odometry reset: a pose of (0, 0, 0). */
    for (;;) {
        size_t n = next_scan(ulms);
        read_scan(scan_buf, range_m, &x, &y, &h, &size);
        consume(n);
        if (fabs(x) < 1e-3 && fabs(y) < 1e-3 && fabs(h) < 1e-3) break;
    }
    printf("layout size %d count %d\n", size, BEAMS);
    printf("start %.4f %.4f %.4f\n", x, y, h);
    /* The robot ahead, first straight ahead; then where it was, in odometry (world) terms. */
    double ahead_wx = 0, ahead_wy = 0, integral = 0, driven = 0, last_x = x, last_y = y;
    int tracking = 0, steps = 0, seen = 0, still = 0;
    char line[128], drain[4096];
    while (steps < 3000) {
        size_t n = next_scan(ulms);
        read_scan(scan_buf, range_m, &x, &y, &h, &size);
        consume(n);
        while (read(mrc, drain, sizeof drain) > 0) {} /* mrc's replies are not needed */
        steps++;
        double want_x = 0.6, want_y = 0.0;
        if (tracking) { /* the last fix, in this scan's laser frame */
            double dx = ahead_wx - x, dy = ahead_wy - y;
            want_x = cos(h) * dx + sin(h) * dy - LIDAR_X_M;
            want_y = -sin(h) * dx + cos(h) * dy;
        }
        /* Found first straight ahead; once tracked, anywhere in the sensor's view. */
        double tx, ty, v = 0, omega = 0;
        if (find_ahead(range_m, tracking ? 89.0 : 30.0, want_x, want_y, &tx, &ty)) {
            seen++;
            tracking = 1;
            double rx = tx + LIDAR_X_M;
            ahead_wx = x + cos(h) * rx - sin(h) * ty;
            ahead_wy = y + sin(h) * rx + cos(h) * ty;
            double e = hypot(tx, ty) - D0_M;
            integral += e * DT_S;
            if (integral < -0.2) integral = -0.2;
            if (integral > 0.6) integral = 0.6;
            v = 1.2 * e + 0.6 * integral;
            if (v < 0 || hypot(tx, ty) < 0.25) v = 0;
            if (v > V_MAX_MPS) v = V_MAX_MPS;
            /* Pure pursuit to the robot ahead, and a turn toward it when it is off to a side
             * (a standing follower would otherwise never turn to a leader turning away). */
            omega = v * 2.0 * ty / (rx * rx + ty * ty) + 0.5 * atan2(ty, rx);
        }
        double left = v - omega * WHEEL_BASE_M / 2, right = v + omega * WHEEL_BASE_M / 2;
        snprintf(line, sizeof line, "motorcmds %.3f %.3f\n", left, right);
        send_line(mrc, line);
        driven += hypot(x - last_x, y - last_y);
        last_x = x;
        last_y = y;
        still = driven > 5.0 && v < 0.01 ? still + 1 : 0;
        if (still >= 30) break;
    }
    send_line(mrc, "motorcmds 0 0\n");
    printf("steps %d seen %d\n", steps, seen);
    printf("driven %.3f\n", driven);
    printf("end %.4f %.4f %.4f\n", x, y, h);
    fflush(stdout);
    return 0;
}
