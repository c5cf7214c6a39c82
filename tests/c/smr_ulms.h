/* A follower's link to ulmsserver: read until one whole scan reply is in `scan_buf`, then drop
 * it once read. */
#ifndef SMR_ULMS_H
#define SMR_ULMS_H

#include "smr_net.h"

static char scan_buf[1 << 17];
static size_t scan_have = 0;

/* Reads ulmsserver until one whole <scanget>...</scanget> is in scan_buf; returns its length. */
static size_t next_scan(int fd) {
    for (;;) {
        char *end = scan_have ? strstr(scan_buf, "</scanget>\n") : NULL;
        if (end) return (size_t)(end - scan_buf) + strlen("</scanget>\n");
        if (scan_have + 4096 >= sizeof scan_buf) scan_have = 0;
        ssize_t n = read(fd, scan_buf + scan_have, sizeof scan_buf - 1 - scan_have);
        if (n <= 0) { fprintf(stderr, "ulmsserver closed\n"); exit(2); }
        scan_have += (size_t)n;
        scan_buf[scan_have] = 0;
    }
}

/* Drops the first n bytes (a scan already read). */
static void consume(size_t n) {
    memmove(scan_buf, scan_buf + n, scan_have - n);
    scan_have -= n;
    scan_buf[scan_have] = 0;
}

#endif
