/*
 * The C peer of the vcan_acquire benchmark (BENCHMARKS.md): a minimal reader of the ADC FD
 * sample stream (drivers/PROTOCOL.md §3.4) on a raw CAN FD socket, as a C programmer would
 * write it against the kernel's SocketCAN API.
 *
 *   can_reader IFACE read|recvmmsg RCVBUF_BYTES
 *
 * It opens socket(PF_CAN, SOCK_RAW, CAN_RAW), enables CAN_RAW_FD_FRAMES, sets the receive
 * buffer (SO_RCVBUFFORCE, else SO_RCVBUF), binds to IFACE and prints "ready". Then, for each
 * line "go N FIRST_INDEX" on stdin, it reads N frames and prints one line
 * "done <frames> <ns> <checksum> <bad>", timed (CLOCK_MONOTONIC) from just before the first
 * read to after the last frame is checked. "quit" (or EOF) ends it.
 *
 * Per frame, what a minimal consumer of the stream does: the read returned a whole
 * struct canfd_frame (CANFD_MTU), the id is a stream id (0x180 + node, standard), the count
 * is 1..4 and the length holds 10 + 12·count bytes, the sequence counter follows the previous
 * frame's and the 48-bit first_index is the one expected (no gap); every i24 sample is
 * sign-extended and summed into the checksum (with first_index), which the benchmark compares
 * with what the sender encoded. Frames that fail a check are counted as bad.
 *
 * Modes: "read" is one read() per frame (the usual loop of SocketCAN examples); "recvmmsg"
 * takes up to 64 frames per system call (what a performance-minded C programmer would write).
 * A read that waits more than 2 s (SO_RCVTIMEO) ends the batch short: frames were dropped.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#define BATCH 64

static int32_t i24(const uint8_t *b) {
    return (int32_t)((uint32_t)b[0] << 8 | (uint32_t)b[1] << 16 | (uint32_t)b[2] << 24) >> 8;
}

static uint64_t u48(const uint8_t *b) {
    uint64_t v = 0;
    for (int i = 5; i >= 0; i--) v = v << 8 | b[i];
    return v;
}

struct state {
    uint64_t next_index;
    int have_seq;
    uint8_t next_seq;
    int64_t checksum;
    uint64_t bad;
};

/* Checks one frame of `nbytes` bytes and adds its samples to the checksum. */
static void consume(struct state *s, const struct canfd_frame *f, ssize_t nbytes) {
    if (nbytes != CANFD_MTU || (f->can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) ||
        (f->can_id & 0x780) != 0x180 || (f->can_id & 0x7F) == 0) {
        s->bad++;
        return;
    }
    unsigned count = f->data[1];
    if (count < 1 || count > 4 || f->len < 10 + 12 * count) {
        s->bad++;
        return;
    }
    uint64_t first = u48(f->data + 4);
    if ((s->have_seq && f->data[0] != s->next_seq) || first != s->next_index) s->bad++;
    s->have_seq = 1;
    s->next_seq = (uint8_t)(f->data[0] + 1);
    s->next_index = first + count;
    int64_t sum = (int64_t)first;
    const uint8_t *p = f->data + 10;
    for (unsigned k = 0; k < 4 * count; k++, p += 3) sum += i24(p);
    s->checksum += sum;
}

int main(int argc, char **argv) {
    if (argc != 4 || (strcmp(argv[2], "read") && strcmp(argv[2], "recvmmsg"))) {
        fprintf(stderr, "usage: %s IFACE read|recvmmsg RCVBUF_BYTES\n", argv[0]);
        return 2;
    }
    int batch = strcmp(argv[2], "recvmmsg") == 0;
    int rcvbuf = atoi(argv[3]);
    int s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0) {
        perror("socket");
        return 1;
    }
    int on = 1;
    if (setsockopt(s, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &on, sizeof on) < 0) {
        perror("CAN_RAW_FD_FRAMES");
        return 1;
    }
    if (setsockopt(s, SOL_SOCKET, SO_RCVBUFFORCE, &rcvbuf, sizeof rcvbuf) < 0 &&
        setsockopt(s, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf) < 0) {
        perror("SO_RCVBUF");
        return 1;
    }
    struct timeval tv = {.tv_sec = 2};
    setsockopt(s, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    struct sockaddr_can addr = {.can_family = AF_CAN, .can_ifindex = if_nametoindex(argv[1])};
    if (addr.can_ifindex == 0 || bind(s, (struct sockaddr *)&addr, sizeof addr) < 0) {
        perror(argv[1]);
        return 1;
    }
    printf("ready\n");
    fflush(stdout);

    static struct canfd_frame frames[BATCH];
    static struct iovec iov[BATCH];
    static struct mmsghdr msgs[BATCH];
    for (int i = 0; i < BATCH; i++) {
        iov[i] = (struct iovec){.iov_base = &frames[i], .iov_len = sizeof frames[i]};
        msgs[i].msg_hdr = (struct msghdr){.msg_iov = &iov[i], .msg_iovlen = 1};
    }
    char line[128];
    while (fgets(line, sizeof line, stdin)) {
        unsigned long long n, first;
        if (sscanf(line, "go %llu %llu", &n, &first) != 2) break;
        struct state st = {.next_index = first};
        uint64_t got = 0;
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        if (batch) {
            while (got < n) {
                unsigned want = n - got < BATCH ? (unsigned)(n - got) : BATCH;
                int r = recvmmsg(s, msgs, want, 0, NULL);
                if (r <= 0) break;
                for (int i = 0; i < r; i++) consume(&st, &frames[i], msgs[i].msg_len);
                got += (uint64_t)r;
            }
        } else {
            while (got < n) {
                ssize_t r = read(s, &frames[0], sizeof frames[0]);
                if (r <= 0) break;
                consume(&st, &frames[0], r);
                got++;
            }
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        long long ns = (t1.tv_sec - t0.tv_sec) * 1000000000LL + (t1.tv_nsec - t0.tv_nsec);
        printf("done %llu %lld %lld %llu\n", (unsigned long long)got, ns, (long long)st.checksum,
               (unsigned long long)st.bad);
        fflush(stdout);
    }
    close(s);
    return 0;
}
