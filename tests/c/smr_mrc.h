/* A leader's link to mrc: connect, write a line, read mrc's lines (stream lines skipped), queue
 * a statement and take its id from "IDnn queued", wait for a statement to start and for the
 * robot to stand still. */
#ifndef SMR_MRC_H
#define SMR_MRC_H

#include "smr_net.h"

static FILE *mrc_in;
static int mrc_fd;

static void mrc_connect(const char *host, int port) {
    mrc_fd = connect_to(host, port);
    mrc_in = fdopen(dup(mrc_fd), "r");
}

static void say(const char *line) { send_line(mrc_fd, line); }

/* The next line from mrc that is not a stream line. */
static char *next_line(char *line, int size) {
    for (;;) {
        if (!fgets(line, size, mrc_in)) { fprintf(stderr, "mrc closed\n"); exit(2); }
        if (strncmp(line, "stream", 6) != 0) return line;
    }
}

/* Queues one statement (a line ending in a newline) and returns its id. */
static int queue(const char *statement) {
    char line[512];
    say(statement);
    for (;;) {
        int id;
        next_line(line, sizeof line);
        if (sscanf(line, "ID%d queued", &id) == 1) return id;
        if (strstr(line, "error")) { fprintf(stderr, "mrc: %s", line); exit(2); }
    }
}

/* Waits, through mrc's events (getevent, a second at a time, at most `events` times), for
 * statement `id` to start; returns 0 if it never did. */
static int wait_started(int id, int events) {
    char want[64], line[512];
    snprintf(want, sizeof want, "ID%d started", id);
    for (int k = 0; k < events; k++) {
        say("getevent 1\n");
        for (;;) {
            next_line(line, sizeof line);
            if (strncmp(line, "ID", 2) == 0 && strstr(line, "queued")) continue;
            break;
        }
        if (strncmp(line, want, strlen(want)) == 0) return 1;
    }
    return 0;
}

/* Waits (at most 10 s) for the robot to stand still and gives its odometry pose. */
static void wait_still(double *x, double *y, double *th) {
    char line[512];
    double v = 1;
    for (int k = 0; k < 100 && (v > 0.002 || v < -0.002); k++) {
        usleep(100000);
        say("eval $odox;$odoy;$odoth;$odovelocity\n");
        for (;;) {
            next_line(line, sizeof line);
            if (sscanf(line, "%lf %lf %lf %lf", x, y, th, &v) == 4) break;
        }
    }
}

#endif
