/* A leader's SMR program: it resets odometry, queues every line of an SMR-CL route file on
 * mrc (the thesis's route, in the test), waits for the route's last statement to start
 * through mrc's events and for the robot to stand still, and prints "end x y th".
 * Robot address compiled in (-DROBOT_HOST, -DMRC_PORT), the route from -DROUTE_FILE. */
#include "smr_mrc.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#ifndef ROBOT_HOST
#error "compile with -DROBOT_HOST=\"a.b.c.d\" -DMRC_PORT=n -DROUTE_FILE=\"path\""
#endif

int main(void) {
    FILE *route = fopen(ROUTE_FILE, "r");
    if (!route) { perror(ROUTE_FILE); return 2; }
    mrc_connect(ROBOT_HOST, MRC_PORT);
    queue("set \"$odox\" 0\n");
    queue("set \"$odoy\" 0\n");
    queue("set \"$odoth\" 0\n");
    char statement[512];
    int last = -1, statements = 0;
    while (fgets(statement, sizeof statement, route)) {
        if (strspn(statement, " \t\r\n") == strlen(statement)) continue;
        if (statement[strlen(statement) - 1] != '\n') strcat(statement, "\n");
        last = queue(statement);
        statements++;
    }
    fclose(route);
    printf("queued %d\n", statements);
    fflush(stdout);
    char want[64], line[512];
    snprintf(want, sizeof want, "ID%d started", last);
    int started = 0;
    for (int k = 0; k < 3000 && !started; k++) { /* events, or a timeout a second */
        say("getevent 1\n");
        for (;;) {
            next_line(line, sizeof line);
            if (strncmp(line, "ID", 2) == 0 && strstr(line, "queued")) continue;
            break;
        }
        if (strncmp(line, want, strlen(want)) == 0) started = 1;
    }
    if (!started) { fprintf(stderr, "the route's last statement never started\n"); return 1; }
    double x = 0, y = 0, th = 0, v = 1;
    for (int k = 0; k < 100 && (v > 0.002 || v < -0.002); k++) {
        usleep(100000);
        say("eval $odox;$odoy;$odoth;$odovelocity\n");
        for (;;) {
            next_line(line, sizeof line);
            if (sscanf(line, "%lf %lf %lf %lf", &x, &y, &th, &v) == 4) break;
        }
    }
    printf("end %.4f %.4f %.4f\n", x, y, th);
    fflush(stdout);
    say("logoff\n");
    return 0;
}
