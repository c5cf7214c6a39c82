/* What every example SMR program needs: a TCP connection to one of the robot's servers,
 * retried for up to 10 s while the simulator starts, and a line written to it. */
#ifndef SMR_NET_H
#define SMR_NET_H

#include <arpa/inet.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

static int connect_to(const char *host, int port) {
    for (int attempt = 0; attempt < 200; attempt++) {
        int fd = socket(AF_INET, SOCK_STREAM, 0);
        struct sockaddr_in a;
        memset(&a, 0, sizeof a);
        a.sin_family = AF_INET;
        a.sin_port = htons((unsigned short)port);
        inet_pton(AF_INET, host, &a.sin_addr);
        if (connect(fd, (struct sockaddr *)&a, sizeof a) == 0) return fd;
        close(fd);
        usleep(50000);
    }
    fprintf(stderr, "cannot connect to %s:%d\n", host, port);
    exit(2);
}

static void send_line(int fd, const char *line) {
    if (write(fd, line, strlen(line)) < 0) { perror("write"); exit(2); }
}

#endif
