/* A leader's link to mrc: connect, write a line, read mrc's lines (stream lines skipped), queue
 * a statement and take its id from "IDnn queued". */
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

#endif
