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
    if (!wait_started(last, 60)) { fprintf(stderr, "the route's stop never started\n"); return 1; }
    double x = 0, y = 0, th = 0;
    wait_still(&x, &y, &th);
    char line[512];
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
