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
    if (!wait_started(last, 3000)) { fprintf(stderr, "the route's last statement never started\n"); return 1; }
    double x = 0, y = 0, th = 0;
    wait_still(&x, &y, &th);
    printf("end %.4f %.4f %.4f\n", x, y, th);
    fflush(stdout);
    say("logoff\n");
    return 0;
}
