/* A leader's SMR program, written to docs/protocols.md: it queues a route on mrc (fwd, turn,
 * drive with a stop condition, stop), logs odometry with `log` and saves it with
 * `control "savelog"`, waits for the route's end through mrc's events, and prints where the
 * robot ended: "end x y th". Robot address compiled in (-DROBOT_HOST, -DMRC_PORT), log file
 * from -DLOG_FILE. */
#include "smr_mrc.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#ifndef ROBOT_HOST
#error "compile with -DROBOT_HOST=\"a.b.c.d\" -DMRC_PORT=n -DLOG_FILE=\"path\""
#endif

int main(void) {
    mrc_connect(ROBOT_HOST, MRC_PORT);
    queue("set \"$odox\" 0\n");
    queue("set \"$odoy\" 0\n");
    queue("set \"$odoth\" 0\n");
    queue("log \"$time\" \"$odox\" \"$odoy\" \"$odoth\"\n");
    queue("fwd 0.5 @v 0.2\n");
    queue("turn 90\n");
    queue("drive @v0.2 :($drivendist > 0.3)\n");
    int last = queue("stop\n");
    char want[64], line[512];
    snprintf(want, sizeof want, "ID%d started", last);
    int started = 0;
    for (int k = 0; k < 60 && !started; k++) { /* at most a minute */
        say("getevent 1\n");
        for (;;) {
            next_line(line, sizeof line);
            if (strncmp(line, "ID", 2) == 0 && strstr(line, "queued")) continue;
            break;
        }
        if (strncmp(line, want, strlen(want)) == 0) started = 1;
    }
    if (!started) { fprintf(stderr, "the route's stop never started\n"); return 1; }
    double x, y, th, v = 1;
    for (int k = 0; k < 100 && (v > 0.002 || v < -0.002); k++) {
        usleep(100000);
        say("eval $odox;$odoy;$odoth;$odovelocity\n");
        for (;;) {
            next_line(line, sizeof line);
            if (sscanf(line, "%lf %lf %lf %lf", &x, &y, &th, &v) == 4) break;
        }
    }
    say("control \"savelog\" \"" LOG_FILE "\"\n");
    say("eval $odox\n"); /* answered after savelog: the file is written */
    for (;;) {
        next_line(line, sizeof line);
        double d;
        if (sscanf(line, "%lf", &d) == 1) break;
    }
    printf("end %.4f %.4f %.4f\n", x, y, th);
    fflush(stdout);
    say("logoff\n");
    return 0;
}
