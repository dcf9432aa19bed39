/*
 * c_decoder_fuzz.c -- libFuzzer harnesses for the C link decoder (firmware_c/link/qs_link.c).
 *
 * Built twice by `make -C firmware_c/link fuzz` (clang -fsanitize=fuzzer,address,undefined):
 *   -DQS_FUZZ_SIGNED=0  build/fuzz_raw:    the input is one datagram, given to qs_link_parse
 *                       (all types), to an onboard endpoint that answered the vectors' HELLO and
 *                       to a master endpoint that sent it.
 *   -DQS_FUZZ_SIGNED=1  build/fuzz_signed: the input is a sequence of records (fuzz/README.md,
 *                       same format as fuzz/python_decoder_fuzz.py --mode=signed), each a
 *                       well-formed packet built from the fuzzer's bytes and signed with the
 *                       test key, so the fuzzer reaches the field checks, handshake, sessions
 *                       and replay window behind the tag check.
 * Invariants are checked with abort(): verdict in range, *out zeroed unless ok, counters add
 * up, a signed packet is never bad_tag, a corrupted one never ok, accepted fields as encoded.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <sodium.h>

#include "qs_link.h"

#ifndef QS_FUZZ_SIGNED
#define QS_FUZZ_SIGNED 0
#endif

#define CTL_FIX 0x04u
#define CTL_SMALLSEQ 0x08u
#define CTL_CORRUPT 0x10u

static uint8_t g_key[QS_LINK_KEY_BYTES];

#define CHECK(c)       \
  do {                 \
    if (!(c)) abort(); \
  } while (0)

static int is_zero(const void* p, size_t n) {
  const uint8_t* b = (const uint8_t*)p;
  size_t i;
  for (i = 0; i < n; ++i)
    if (b[i]) return 0;
  return 1;
}

static uint32_t counted(const qs_link_endpoint_t* e) {
  uint32_t s = 0;
  int i;
  for (i = 0; i < QS_LINK_REASON_COUNT; ++i) s += e->counters[i];
  return s;
}

static void check_verdict(int r, const qs_link_packet_t* out, const qs_link_endpoint_t* e,
                          uint32_t n_rx) {
  CHECK(r >= 0 && r < QS_LINK_REASON_COUNT);
  if (r != QS_LINK_OK) CHECK(is_zero(out, sizeof *out));
  if (e) {
    CHECK(counted(e) == n_rx);
    if (r == QS_LINK_OK && out->newest) CHECK(out->seq == e->rx.top);
  }
}

static size_t type_size(unsigned t) {
  static const size_t sizes[5] = {0, 40, 64, 80, 80};
  return sizes[t];
}

int LLVMFuzzerInitialize(int* argc, char*** argv);
int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);

int LLVMFuzzerInitialize(int* argc, char*** argv) {
  unsigned i;
  (void)argc;
  (void)argv;
  if (qs_link_init() != QS_LINK_OK) abort();
  for (i = 0; i < QS_LINK_KEY_BYTES; ++i) g_key[i] = (uint8_t)(0x40u + i);
  return 0;
}

#if !QS_FUZZ_SIGNED
static const uint8_t kNm[16] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15};
static const uint8_t kNo[16] = {0xf0, 0xe1, 0xd2, 0xc3, 0xb4, 0xa5, 0x96, 0x87,
                                0x78, 0x69, 0x5a, 0x4b, 0x3c, 0x2d, 0x1e, 0x0f};

int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  qs_link_endpoint_t onboard, master;
  qs_link_packet_t out;
  uint8_t hello[QS_LINK_MAX_SIZE], reply[QS_LINK_MAX_SIZE];
  size_t reply_len = 0;
  int r;
  r = qs_link_parse(g_key, data, size, 0x1Eu, &out);
  check_verdict(r, &out, NULL, 0);
  if (r == QS_LINK_OK) CHECK(size == type_size(out.type));

  CHECK(qs_link_endpoint_init(&onboard, g_key) == QS_LINK_OK);
  CHECK(qs_link_encode_hello(hello, sizeof hello, g_key, kNm) == QS_LINK_HELLO_SIZE);
  r = qs_link_onboard_receive(&onboard, hello, QS_LINK_HELLO_SIZE, kNo, &out, reply,
                              sizeof reply, &reply_len);
  CHECK(r == QS_LINK_OK && reply_len == QS_LINK_HELLO_ACK_SIZE);
  r = qs_link_onboard_receive(&onboard, data, size, kNo, &out, reply, sizeof reply, &reply_len);
  check_verdict(r, &out, &onboard, 2);
  if (reply_len) CHECK(r == QS_LINK_OK && out.type == QS_LINK_TYPE_HELLO);

  CHECK(qs_link_endpoint_init(&master, g_key) == QS_LINK_OK);
  CHECK(qs_link_master_hello(&master, hello, sizeof hello, kNm) == QS_LINK_HELLO_SIZE);
  r = qs_link_master_receive(&master, data, size, &out);
  check_verdict(r, &out, &master, 1);
  return 0;
}
#else
/* An endpoint's replay window modelled independently of qs_link_window_t (docs/protocol.md:
 * the highest accepted sequence number and the 63 below it): the list of the sequence
 * numbers accepted in the current session, emptied when the endpoint starts a session. */
#define MODEL_MAX 4096
typedef struct {
  uint64_t top;
  size_t n;
  uint64_t accepted[MODEL_MAX];
} window_model_t;

static void model_judge(window_model_t* m, int r, uint64_t seq) {
  int want;
  size_t k;
  if (r != QS_LINK_OK && r != QS_LINK_E_REPLAY && r != QS_LINK_E_TOO_OLD) return;
  if (seq > m->top) {
    want = QS_LINK_OK;
  } else if (m->top - seq >= QS_LINK_WINDOW_BITS) {
    want = QS_LINK_E_TOO_OLD;
  } else {
    want = QS_LINK_OK;
    for (k = 0; k < m->n; ++k)
      if (m->accepted[k] == seq) want = QS_LINK_E_REPLAY;
  }
  CHECK(r == want);
  if (want == QS_LINK_OK && m->n < MODEL_MAX) {
    m->accepted[m->n++] = seq;
    if (seq > m->top) m->top = seq;
  }
}

typedef struct {
  qs_link_endpoint_t onboard, master;
  uint32_t n_onboard, n_master;
  int has_master_nonce;
  uint8_t master_nonce[16];
  window_model_t model_onboard, model_master;
} state_t;

static void put_u64(uint8_t* p, uint64_t v) {
  unsigned i;
  for (i = 0; i < 8u; ++i) p[i] = (uint8_t)(v >> (8u * i));
}
static uint64_t get_u64(const uint8_t* p) {
  uint64_t v = 0;
  unsigned i;
  for (i = 0; i < 8u; ++i) v |= (uint64_t)p[i] << (8u * i);
  return v;
}

static int to_master(state_t* s, const uint8_t* pkt, size_t len, qs_link_packet_t* out) {
  int r = qs_link_master_receive(&s->master, pkt, len, out);
  check_verdict(r, out, &s->master, ++s->n_master);
  if (r == QS_LINK_OK && out->type == QS_LINK_TYPE_HELLO_ACK) {
    s->has_master_nonce = 0;
    memset(&s->model_master, 0, sizeof s->model_master); /* the master's new session */
  }
  if (len == QS_LINK_FEEDBACK_SIZE && pkt[3] == QS_LINK_TYPE_FEEDBACK)
    model_judge(&s->model_master, r, get_u64(pkt + 16));
  return r;
}

/* One record at data[i..]; returns the offset of the next. */
static size_t record(state_t* s, const uint8_t* data, size_t size, size_t i) {
  uint8_t rec[4 + 56 + 16 + 1], pkt[QS_LINK_MAX_SIZE], reply[QS_LINK_MAX_SIZE], full[32];
  uint8_t hello_buf[QS_LINK_MAX_SIZE];
  qs_link_packet_t out;
  crypto_auth_hmacsha256_state st;
  unsigned ctl = data[i], type = 1u + (ctl & 3u), bit;
  size_t psize = type_size(type), plen = psize - 24u, reply_len = 0, avail, k;
  size_t need = 4u + plen + (type == 1u ? 16u : 0u) + ((ctl & CTL_CORRUPT) ? 1u : 0u);
  long corrupt_at = -1;
  uint8_t* payload = rec + 4;
  uint64_t sid;
  int r;
  double v;

  memset(rec, 0, sizeof rec);
  avail = size - i - 1u;
  memcpy(rec, data + i + 1, avail < need ? avail : need);
  if (type == 2u && (ctl & CTL_FIX)) { /* a HELLO_ACK answering the master's HELLO */
    if (s->has_master_nonce) memcpy(payload + 8, s->master_nonce, 16);
    CHECK(qs_link_session_id(g_key, payload + 8, payload + 24, &sid) == QS_LINK_OK);
    put_u64(payload, sid);
  }
  if (type >= 3u) {
    if (ctl & CTL_FIX) {
      if (type == 3u)
        sid = s->onboard.has_pending ? s->onboard.pending_session_id
                                     : (s->onboard.has_session ? s->onboard.session_id : 0u);
      else
        sid = s->master.has_session ? s->master.session_id : 0u;
      put_u64(payload, sid);
    }
    if (ctl & CTL_SMALLSEQ) put_u64(payload + 8, payload[8] & 0x7Fu);
  }
  pkt[0] = QS_LINK_MAGIC0;
  pkt[1] = QS_LINK_MAGIC1;
  pkt[2] = QS_LINK_VERSION;
  pkt[3] = (uint8_t)type;
  memcpy(pkt + 4, rec, 4u + plen);
  crypto_auth_hmacsha256_init(&st, g_key, sizeof g_key);
  crypto_auth_hmacsha256_update(&st, pkt, psize - 16u);
  crypto_auth_hmacsha256_final(&st, full);
  memcpy(pkt + psize - 16u, full, 16u);
  if (ctl & CTL_CORRUPT) {
    corrupt_at = (long)(rec[need - 1u] % psize);
    bit = ctl >> 5;
    pkt[corrupt_at] ^= (uint8_t)(1u << bit);
  }
  if (type == 1u) {
    memcpy(s->master_nonce, payload, 16);
    s->has_master_nonce = 1;
    CHECK(qs_link_master_hello(&s->master, hello_buf, sizeof hello_buf, payload) ==
          QS_LINK_HELLO_SIZE);
    r = qs_link_onboard_receive(&s->onboard, pkt, psize, payload + 16, &out, reply, sizeof reply,
                                &reply_len);
    check_verdict(r, &out, &s->onboard, ++s->n_onboard);
  } else if (type == 3u) {
    const int had_pending = s->onboard.has_pending;
    r = qs_link_onboard_receive(&s->onboard, pkt, psize, NULL, &out, reply, sizeof reply,
                                &reply_len);
    check_verdict(r, &out, &s->onboard, ++s->n_onboard);
    CHECK(reply_len == 0u);
    if (had_pending && !s->onboard.has_pending) /* this COMMAND started the session */
      memset(&s->model_onboard, 0, sizeof s->model_onboard);
    model_judge(&s->model_onboard, r, get_u64(pkt + 16));
  } else {
    r = to_master(s, pkt, psize, &out);
  }
  if (corrupt_at < 0) {
    CHECK(r != QS_LINK_E_TAG);
  } else {
    CHECK(r != QS_LINK_OK);
    if (corrupt_at >= 4) CHECK(r == QS_LINK_E_TAG);
  }
  if (r == QS_LINK_OK && type >= 3u) {
    CHECK(out.session_id == get_u64(payload) && out.seq == get_u64(payload + 8) &&
          out.t_send_ns == get_u64(payload + 16) && out.t_echo_ns == get_u64(payload + 24));
    CHECK(out.seq >= 1u && out.status == (uint32_t)get_u64(rec));
    CHECK((out.status & ~QS_LINK_STATUS_MASK) == 0u);
    for (k = 0; k < 3u; ++k) {
      uint64_t bits = get_u64(payload + 32 + 8u * k);
      memcpy(&v, &bits, sizeof v);
      CHECK(isfinite(v) && memcmp(&v, &out.v[k], sizeof v) == 0);
    }
  }
  if (type == 1u && r == QS_LINK_OK) {
    CHECK(reply_len == QS_LINK_HELLO_ACK_SIZE);
    CHECK(to_master(s, reply, reply_len, &out) == QS_LINK_OK);
  }
  return i + 1u + need;
}

int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static state_t s;
  size_t i = 0;
  memset(&s, 0, sizeof s);
  CHECK(qs_link_endpoint_init(&s.onboard, g_key) == QS_LINK_OK);
  CHECK(qs_link_endpoint_init(&s.master, g_key) == QS_LINK_OK);
  while (i < size && i < 4096u) i = record(&s, data, size, i);
  return 0;
}
#endif
