/* The floor of a 1 kHz tick's I/O on this host, in C: sleep to an absolute deadline, drain a
   UNIX datagram socket without waiting, send one 16-byte datagram to the peer.  The peer sends two
   datagrams per ms on its own schedule, or (WAKE set) waits in recv() for ours, as the emulator
   waits on its CAN socket.  Prints p50/p90/p99 of the work (wake -> after the send) in us over the
   last two thirds of N ticks (argv[1], default 20000).  The reference for the loop's
   timing/work_us: what a tick costs that does nothing but its system calls (test_bench_tick_floor). */
#define _GNU_SOURCE
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <signal.h>
static long ns(struct timespec *t) { return t->tv_sec * 1000000000L + t->tv_nsec; }
static int cmp(const void *a, const void *b) { long x = *(long *)a, y = *(long *)b; return (x > y) - (x < y); }
static void add(struct timespec *t, long d) { t->tv_nsec += d; while (t->tv_nsec >= 1000000000L) { t->tv_nsec -= 1000000000L; t->tv_sec++; } }
int main(int argc, char **argv) {
    int n = argc > 1 ? atoi(argv[1]) : 20000;
    int sv[2]; socketpair(AF_UNIX, SOCK_DGRAM, 0, sv);
    pid_t peer = fork();
    char buf[256]; memset(buf, 1, sizeof buf);
    if (peer == 0) {                       /* the peer: a 1 kHz sender that drains what it gets */
        struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t);
        for (;;) { if (getenv("WAKE")) { recv(sv[1], buf, sizeof buf, 0); } else { add(&t, 1000000); clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, 0); }
            while (recv(sv[1], buf, sizeof buf, MSG_DONTWAIT) > 0) {}
            send(sv[1], buf, 16, MSG_DONTWAIT); send(sv[1], buf, 16, MSG_DONTWAIT); }
    }
    long *w = malloc(sizeof(long) * n); struct timespec t, a, b; clock_gettime(CLOCK_MONOTONIC, &t);
    for (int i = 0; i < n; i++) {
        add(&t, 1000000); clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, 0);
        clock_gettime(CLOCK_MONOTONIC, &a);
        while (recv(sv[0], buf, sizeof buf, MSG_DONTWAIT) > 0) {}
        send(sv[0], buf, 16, MSG_DONTWAIT);
        clock_gettime(CLOCK_MONOTONIC, &b); w[i] = ns(&b) - ns(&a);
    }
    kill(peer, SIGKILL); waitpid(peer, 0, 0);
    qsort(w + n / 3, n - n / 3, sizeof(long), cmp); long *s = w + n / 3; int m = n - n / 3;
    printf("work p50 %.1f p90 %.1f p99 %.1f us\n", s[m / 2] / 1e3, s[m * 9 / 10] / 1e3, s[m * 99 / 100] / 1e3);
    return 0;
}
