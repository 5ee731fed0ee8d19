/*
 * line_client.c: drive the console over its JSON-lines TCP socket from C.
 *
 * Connects, authenticates, takes the operator lease, queues one end-effector via point,
 * prints every reply line and exits 0 if the via point was accepted.
 *
 *   gcc -O2 -Wall -o line_client examples/line_client.c
 *   ./line_client 127.0.0.1 8001 "$CONSOLE_TOKEN" 0.5 4.6 0.2
 *
 * Arguments: host port token x y theta (metres, metres, radians clockwise from +y).
 * The token must not contain '"' or '\\' (generated tokens are URL-safe).
 */
#include <netdb.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#define LINE_MAX_BYTES 65536
#define TIMEOUT_S 5

static char buf[LINE_MAX_BYTES];
static size_t buf_len = 0;

static int connect_to(const char *host, const char *port) {
    struct addrinfo hints, *res, *p;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    if (getaddrinfo(host, port, &hints, &res) != 0) return -1;
    int fd = -1;
    for (p = res; p != NULL; p = p->ai_next) {
        fd = socket(p->ai_family, p->ai_socktype, p->ai_protocol);
        if (fd < 0) continue;
        struct timeval tv = {TIMEOUT_S, 0};
        setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
        if (connect(fd, p->ai_addr, p->ai_addrlen) == 0) break;
        close(fd);
        fd = -1;
    }
    freeaddrinfo(res);
    return fd;
}

static int send_line(int fd, const char *line) {
    size_t n = strlen(line), off = 0;
    while (off < n) {
        ssize_t w = send(fd, line + off, n - off, 0);
        if (w <= 0) return -1;
        off += (size_t)w;
    }
    return send(fd, "\n", 1, 0) == 1 ? 0 : -1;
}

/* Read one reply line into out (without the newline); returns its length or -1. */
static int read_line(int fd, char *out, size_t cap) {
    for (;;) {
        char *nl = memchr(buf, '\n', buf_len);
        if (nl != NULL) {
            size_t n = (size_t)(nl - buf);
            if (n >= cap) return -1;
            memcpy(out, buf, n);
            out[n] = '\0';
            memmove(buf, nl + 1, buf_len - n - 1);
            buf_len -= n + 1;
            return (int)n;
        }
        if (buf_len == sizeof buf) return -1;
        ssize_t r = recv(fd, buf + buf_len, sizeof buf - buf_len, 0);
        if (r <= 0) return -1;
        buf_len += (size_t)r;
    }
}

static int request(int fd, const char *line, char *reply, size_t cap) {
    if (send_line(fd, line) != 0) return -1;
    if (read_line(fd, reply, cap) < 0) return -1;
    printf("%s\n", reply);
    return 0;
}

int main(int argc, char **argv) {
    if (argc != 7) {
        fprintf(stderr, "usage: %s host port token x y theta\n", argv[0]);
        return 2;
    }
    double x = strtod(argv[4], NULL), y = strtod(argv[5], NULL), theta = strtod(argv[6], NULL);
    int fd = connect_to(argv[1], argv[2]);
    if (fd < 0) {
        fprintf(stderr, "cannot connect to %s:%s\n", argv[1], argv[2]);
        return 1;
    }
    static char line[LINE_MAX_BYTES], reply[LINE_MAX_BYTES];

    snprintf(line, sizeof line, "{\"type\":\"auth\",\"token\":\"%s\"}", argv[3]);
    if (request(fd, line, reply, sizeof reply) != 0 || !strstr(reply, "\"auth_ok\"")) {
        fprintf(stderr, "authentication failed\n");
        close(fd);
        return 1;
    }
    if (request(fd, "{\"type\":\"lease_acquire\",\"id\":\"lease\"}", reply, sizeof reply) != 0
        || !strstr(reply, "\"held\":true")) {
        fprintf(stderr, "no lease\n");
        close(fd);
        return 1;
    }
    snprintf(line, sizeof line,
             "{\"type\":\"via_points\",\"id\":\"c1\",\"points\":[{\"x\":%.6f,\"y\":%.6f,"
             "\"theta\":%.6f}]}",
             x, y, theta);
    if (request(fd, line, reply, sizeof reply) != 0) {
        fprintf(stderr, "no reply\n");
        close(fd);
        return 1;
    }
    int ok = strstr(reply, "\"type\":\"ack\"") && strstr(reply, "\"ok\":true");
    request(fd, "{\"type\":\"lease_release\",\"id\":\"bye\"}", reply, sizeof reply);
    close(fd);
    return ok ? 0 : 3;
}
