/* test_link.c -- unit tests of qs_link (make test).  The cross-language vectors are checked
 * by tests/protocol_test.py through qs_link_cli. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "qs_link.h"

static int failures = 0;
#define CHECK(cond)                                                    \
  do {                                                                 \
    if (!(cond)) {                                                     \
      fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
      failures++;                                                      \
    }                                                                  \
  } while (0)

static uint8_t key[QS_LINK_KEY_BYTES];
static const uint8_t nm[QS_LINK_NONCE_BYTES] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16};
static const uint8_t no[QS_LINK_NONCE_BYTES] = {0xa0, 0xa1, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7,
                                                0xa8, 0xa9, 0xaa, 0xab, 0xac, 0xad, 0xae, 0xaf};

/* Handshake master <-> onboard; returns 1 on success. */
static int handshake(qs_link_endpoint_t* m, qs_link_endpoint_t* o, const uint8_t* nonce_m) {
  uint8_t hello[QS_LINK_MAX_SIZE], ack[QS_LINK_MAX_SIZE], cmd[QS_LINK_MAX_SIZE];
  size_t ack_len = 0;
  qs_link_packet_t p;
  const double q[3] = {0.0, 0.0, 0.0};
  int n = qs_link_master_hello(m, hello, sizeof hello, nonce_m);
  if (n != QS_LINK_HELLO_SIZE) return 0;
  if (qs_link_onboard_receive(o, hello, (size_t)n, NULL, &p, ack, sizeof ack, &ack_len) != 0)
    return 0;
  if (ack_len != QS_LINK_HELLO_ACK_SIZE) return 0;
  if (qs_link_master_receive(m, ack, ack_len, &p) != QS_LINK_OK) return 0;
  n = qs_link_master_command(m, cmd, sizeof cmd, 1, 0, q);
  if (n != QS_LINK_COMMAND_SIZE) return 0;
  return qs_link_onboard_receive(o, cmd, (size_t)n, NULL, &p, ack, sizeof ack, &ack_len) ==
         QS_LINK_OK;
}

int main(void) {
  qs_link_endpoint_t m, o;
  qs_link_packet_t p;
  uint8_t pkt[QS_LINK_MAX_SIZE + 8], fb[QS_LINK_MAX_SIZE], reply[QS_LINK_MAX_SIZE];
  size_t reply_len;
  const double q[3] = {0.25, -1.5, 3e-3};
  const double y[3] = {-0.125, 2.0, 1e300};
  uint64_t sid1;
  int n, i;
  unsigned k;

  CHECK(qs_link_init() == QS_LINK_OK);
  for (k = 0; k < sizeof key; ++k) key[k] = (uint8_t)k;
  CHECK(qs_link_endpoint_init(&m, key) == QS_LINK_OK);
  CHECK(qs_link_endpoint_init(&o, key) == QS_LINK_OK);

  /* No session yet. */
  CHECK(qs_link_master_command(&m, pkt, sizeof pkt, 1, 0, q) == QS_LINK_E_STATE);
  CHECK(handshake(&m, &o, nm));
  CHECK(m.has_session && o.has_session && m.session_id == o.session_id);
  sid1 = m.session_id;

  /* A non-finite q or y is refused before a sequence number is used (the receiver would
   * drop it as malformed; the Python sender refuses it too). */
  {
    const double nan_q[3] = {0.0, NAN, 0.0};
    const double inf_y[3] = {HUGE_VAL, 0.0, 0.0};
    const uint64_t seq_m = m.tx_seq, seq_o = o.tx_seq;
    CHECK(qs_link_master_command(&m, pkt, sizeof pkt, 1, 0, nan_q) == QS_LINK_E_ARG);
    CHECK(qs_link_onboard_feedback(&o, fb, sizeof fb, 1, 0, 0u, inf_y) == QS_LINK_E_ARG);
    CHECK(m.tx_seq == seq_m && o.tx_seq == seq_o);
  }

  /* Round trip of COMMAND and FEEDBACK. */
  n = qs_link_master_command(&m, pkt, sizeof pkt, 123456789u, 42u, q);
  CHECK(n == QS_LINK_COMMAND_SIZE);
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n, NULL, &p, reply, sizeof reply, &reply_len) ==
        QS_LINK_OK);
  CHECK(p.seq == 2 && p.t_send_ns == 123456789u && p.t_echo_ns == 42u && p.newest == 1);
  CHECK(p.v[0] == q[0] && p.v[1] == q[1] && p.v[2] == q[2]);
  /* Replay. */
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n, NULL, &p, reply, sizeof reply, &reply_len) ==
        QS_LINK_E_REPLAY);
  /* Truncated, oversized, forged, wrong version, bad type, bad magic. */
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n - 1, NULL, &p, reply, sizeof reply,
                                &reply_len) == QS_LINK_E_TRUNCATED);
  CHECK(qs_link_onboard_receive(&o, pkt, 3, NULL, &p, reply, sizeof reply, &reply_len) ==
        QS_LINK_E_TRUNCATED);
  pkt[n] = 0;
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n + 1, NULL, &p, reply, sizeof reply,
                                &reply_len) == QS_LINK_E_OVERSIZED);
  pkt[45] ^= 1u;
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n, NULL, &p, reply, sizeof reply, &reply_len) ==
        QS_LINK_E_TAG);
  pkt[45] ^= 1u;
  pkt[2] = 2;
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n, NULL, &p, reply, sizeof reply, &reply_len) ==
        QS_LINK_E_VERSION);
  pkt[2] = 1;
  pkt[3] = QS_LINK_TYPE_FEEDBACK; /* wrong direction */
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n, NULL, &p, reply, sizeof reply, &reply_len) ==
        QS_LINK_E_TYPE);
  pkt[3] = 99;
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n, NULL, &p, reply, sizeof reply, &reply_len) ==
        QS_LINK_E_TYPE);
  pkt[3] = QS_LINK_TYPE_COMMAND;
  pkt[0] = 'X';
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n, NULL, &p, reply, sizeof reply, &reply_len) ==
        QS_LINK_E_MAGIC);

  /* Window: reordering accepted once, too old refused. */
  {
    uint8_t held[70][QS_LINK_COMMAND_SIZE];
    for (i = 0; i < 70; ++i)
      CHECK(qs_link_master_command(&m, held[i], sizeof held[i], 0, 0, q) == QS_LINK_COMMAND_SIZE);
    /* seq 3..72 in held[0..69]; deliver the newest first */
    CHECK(qs_link_onboard_receive(&o, held[69], QS_LINK_COMMAND_SIZE, NULL, &p, reply,
                                  sizeof reply, &reply_len) == QS_LINK_OK && p.newest == 1);
    CHECK(qs_link_onboard_receive(&o, held[10], QS_LINK_COMMAND_SIZE, NULL, &p, reply,
                                  sizeof reply, &reply_len) == QS_LINK_OK && p.newest == 0);
    CHECK(qs_link_onboard_receive(&o, held[10], QS_LINK_COMMAND_SIZE, NULL, &p, reply,
                                  sizeof reply, &reply_len) == QS_LINK_E_REPLAY);
    CHECK(qs_link_onboard_receive(&o, held[5], QS_LINK_COMMAND_SIZE, NULL, &p, reply,
                                  sizeof reply, &reply_len) == QS_LINK_E_TOO_OLD);
    CHECK(qs_link_onboard_receive(&o, held[6], QS_LINK_COMMAND_SIZE, NULL, &p, reply,
                                  sizeof reply, &reply_len) == QS_LINK_OK);
  }

  /* Feedback to the master, with a status word. */
  n = qs_link_onboard_feedback(&o, fb, sizeof fb, 7u, 8u, (1u << 3) | (1u << 8), y);
  CHECK(n == QS_LINK_FEEDBACK_SIZE);
  CHECK(qs_link_master_receive(&m, fb, (size_t)n, &p) == QS_LINK_OK);
  CHECK(p.status == ((1u << 3) | (1u << 8)) && p.seq == 1 && p.v[2] == y[2]);
  CHECK(qs_link_onboard_feedback(&o, fb, sizeof fb, 0, 0, 1u << 20, y) == QS_LINK_E_ARG);

  /* Restarted master: new endpoint, new session; old-session packets then refused. */
  n = qs_link_master_command(&m, pkt, sizeof pkt, 0, 0, q); /* old session, not yet sent */
  CHECK(n == QS_LINK_COMMAND_SIZE);
  CHECK(qs_link_endpoint_init(&m, key) == QS_LINK_OK);
  CHECK(handshake(&m, &o, NULL));
  CHECK(m.session_id != sid1 && o.session_id == m.session_id);
  CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n, NULL, &p, reply, sizeof reply, &reply_len) ==
        QS_LINK_E_OLD_SESSION);
  /* Stale HELLO_ACK at the master. */
  {
    uint8_t ack[QS_LINK_HELLO_ACK_SIZE];
    CHECK(qs_link_encode_hello_ack(ack, sizeof ack, key, nm, no) == QS_LINK_HELLO_ACK_SIZE);
    CHECK(qs_link_master_receive(&m, ack, sizeof ack, &p) == QS_LINK_E_UNSOLICITED);
  }
  /* Malformed: authentic but NaN. */
  {
    qs_link_packet_t d;
    memset(&d, 0, sizeof d);
    d.type = QS_LINK_TYPE_COMMAND;
    d.session_id = o.session_id;
    d.seq = 1000;
    d.v[1] = 0.0 / 0.0 * 0.0;
    n = qs_link_encode_data(pkt, sizeof pkt, key, &d);
    CHECK(qs_link_onboard_receive(&o, pkt, (size_t)n, NULL, &p, reply, sizeof reply,
                                  &reply_len) == QS_LINK_E_MALFORMED);
  }
  CHECK(o.counters[QS_LINK_E_TAG] == 1 && o.counters[QS_LINK_E_REPLAY] == 2);
  CHECK(o.counters[QS_LINK_E_TYPE] == 2 && o.counters[QS_LINK_E_MALFORMED] == 1);
  CHECK(o.counters[QS_LINK_E_OLD_SESSION] == 1 && o.counters[QS_LINK_E_TOO_OLD] == 1);
  CHECK(strcmp(qs_link_reason_string(QS_LINK_E_TOO_OLD), "too_old") == 0);

  /* A duplicated HELLO (the network, or a resend before the answer) gets the same HELLO_ACK
   * and leaves one handshake: the master takes the first copy, the onboard side the
   * master's first COMMAND (not an old session). */
  {
    qs_link_endpoint_t m2, o2;
    uint8_t hello[QS_LINK_MAX_SIZE], ack1[QS_LINK_MAX_SIZE], ack2[QS_LINK_MAX_SIZE];
    size_t len1, len2;
    int nh, nc;
    CHECK(qs_link_endpoint_init(&m2, key) == QS_LINK_OK);
    CHECK(qs_link_endpoint_init(&o2, key) == QS_LINK_OK);
    nh = qs_link_master_hello(&m2, hello, sizeof hello, NULL);
    CHECK(nh == QS_LINK_HELLO_SIZE);
    CHECK(qs_link_onboard_receive(&o2, hello, (size_t)nh, NULL, &p, ack1, sizeof ack1, &len1) ==
          QS_LINK_OK);
    CHECK(qs_link_onboard_receive(&o2, hello, (size_t)nh, NULL, &p, ack2, sizeof ack2, &len2) ==
          QS_LINK_OK);
    CHECK(len1 == len2 && memcmp(ack1, ack2, len1) == 0);
    CHECK(qs_link_master_receive(&m2, ack1, len1, &p) == QS_LINK_OK);
    CHECK(qs_link_master_receive(&m2, ack2, len2, &p) == QS_LINK_E_UNSOLICITED);
    nc = qs_link_master_command(&m2, pkt, sizeof pkt, 1, 0, q);
    CHECK(qs_link_onboard_receive(&o2, pkt, (size_t)nc, NULL, &p, reply, sizeof reply,
                                  &reply_len) == QS_LINK_OK);
    CHECK(o2.has_session && o2.session_id == m2.session_id);
    /* a late copy of that HELLO after the session started changes nothing */
    CHECK(qs_link_onboard_receive(&o2, hello, (size_t)nh, NULL, &p, ack2, sizeof ack2, &len2) ==
          QS_LINK_OK);
    CHECK(memcmp(ack1, ack2, len1) == 0 && !o2.has_pending && o2.session_id == m2.session_id);
  }

  if (failures) {
    fprintf(stderr, "test_link: %d failure(s)\n", failures);
    return 1;
  }
  puts("test_link: all checks passed");
  return 0;
}
