/* A minimal SMR program of the thesis's kind, written to docs/protocols.md: it reads the
 * robot's pose and scans from ulmsserver (scanpush cmd='scanget pose', <pose .../>, hex <bin>)
 * and drives with motorcmds on mrc. The robot's address is compiled in (-DROBOT_HOST=...),
 * as in the thesis's programs; run it inside the namespace scripts/smr-netns.sh makes.
 * Prints: "start x y h", "beams N front_mm V", "end x y h". */
#include "smr_ulms.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#ifndef ROBOT_HOST
#error "compile with -DROBOT_HOST=\"a.b.c.d\" -DMRC_PORT=n -DULMS_PORT=n"
#endif

static void pose_of(const char *scan, double *x, double *y, double *h) {
    const char *p = strstr(scan, "<pose");
    if (!p || sscanf(strstr(p, "x=") + 3, "%lf", x) != 1 || sscanf(strstr(p, "y=") + 3, "%lf", y) != 1 ||
        sscanf(strstr(p, "h=") + 3, "%lf", h) != 1) {
        fprintf(stderr, "no pose\n");
        exit(2);
    }
}

/* Beam i's range in mm: four hex digits, low byte then high byte. */
static int beams_of(const char *scan, int want, int *value) {
    const char *b = strstr(scan, "<bin");
    if (!b) return 0;
    b = strchr(b, '>') + 1;
    while (*b == '\n' || *b == '\r' || *b == ' ') b++;
    int n = 0;
    while (b[0] && b[0] != '<' && b[0] != '\n') {
        unsigned lo, hi;
        if (sscanf(b, "%2x%2x", &lo, &hi) != 2) break;
        if (n == want) *value = (int)(lo | hi << 8);
        n++;
        b += 4;
    }
    return n;
}

int main(void) {
    int ulms = connect_to(ROBOT_HOST, ULMS_PORT);
    int mrc = connect_to(ROBOT_HOST, MRC_PORT);
    send_line(ulms, "scanpush cmd='scanget pose'\n");
    double x, y, h;
    size_t n = next_scan(ulms);
    pose_of(scan_buf, &x, &y, &h);
    int front = -1;
    int beams = beams_of(scan_buf, 250, &front);
    consume(n);
    printf("start %.4f %.4f %.4f\n", x, y, h);
    printf("beams %d front_mm %d\n", beams, front);
    send_line(mrc, "motorcmds 0.2 0.2\n");
    for (int k = 0; k < 20; k++) consume(next_scan(ulms)); /* two seconds at 10 Hz */
    send_line(mrc, "motorcmds 0 0\n");
    for (int k = 0; k < 15; k++) consume(next_scan(ulms));
    n = next_scan(ulms);
    pose_of(scan_buf, &x, &y, &h);
    printf("end %.4f %.4f %.4f\n", x, y, h);
    fflush(stdout);
    return 0;
}
