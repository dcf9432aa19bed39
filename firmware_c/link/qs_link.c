/* qs_link.c -- see qs_link.h and docs/protocol.md. */
#include "qs_link.h"

#include <math.h>
#include <string.h>

#include <sodium.h>

typedef char qs_link_double_is_64_bits[(sizeof(double) == 8) ? 1 : -1];

static const char kSessionLabel[] = "quadstep-link-v1 session"; /* 24 bytes, no NUL */
#define SESSION_LABEL_LEN (sizeof(kSessionLabel) - 1u)

/* ---- little-endian helpers ------------------------------------------------------------ */
static void put_u32(uint8_t* p, uint32_t v) {
  unsigned i;
  for (i = 0; i < 4u; ++i) p[i] = (uint8_t)(v >> (8u * i));
}
static void put_u64(uint8_t* p, uint64_t v) {
  unsigned i;
  for (i = 0; i < 8u; ++i) p[i] = (uint8_t)(v >> (8u * i));
}
static uint32_t get_u32(const uint8_t* p) {
  uint32_t v = 0;
  unsigned i;
  for (i = 0; i < 4u; ++i) v |= (uint32_t)p[i] << (8u * i);
  return v;
}
static uint64_t get_u64(const uint8_t* p) {
  uint64_t v = 0;
  unsigned i;
  for (i = 0; i < 8u; ++i) v |= (uint64_t)p[i] << (8u * i);
  return v;
}
static void put_f64(uint8_t* p, double d) {
  uint64_t bits;
  memcpy(&bits, &d, sizeof bits);
  put_u64(p, bits);
}
static double get_f64(const uint8_t* p) {
  uint64_t bits = get_u64(p);
  double d;
  memcpy(&d, &bits, sizeof d);
  return d;
}

static size_t type_size(unsigned type) {
  switch (type) {
    case QS_LINK_TYPE_HELLO: return QS_LINK_HELLO_SIZE;
    case QS_LINK_TYPE_HELLO_ACK: return QS_LINK_HELLO_ACK_SIZE;
    case QS_LINK_TYPE_COMMAND: return QS_LINK_COMMAND_SIZE;
    case QS_LINK_TYPE_FEEDBACK: return QS_LINK_FEEDBACK_SIZE;
    default: return 0;
  }
}

/* tag = HMAC-SHA256(key, msg[0:n])[0:16] */
static void compute_tag(const uint8_t key[QS_LINK_KEY_BYTES], const uint8_t* msg, size_t n,
                        uint8_t tag[QS_LINK_TAG_BYTES]) {
  uint8_t full[crypto_auth_hmacsha256_BYTES];
  crypto_auth_hmacsha256_state st;
  crypto_auth_hmacsha256_init(&st, key, QS_LINK_KEY_BYTES);
  crypto_auth_hmacsha256_update(&st, msg, (unsigned long long)n);
  crypto_auth_hmacsha256_final(&st, full);
  memcpy(tag, full, QS_LINK_TAG_BYTES);
  sodium_memzero(full, sizeof full);
  sodium_memzero(&st, sizeof st);
}

static void put_header(uint8_t* buf, unsigned type, uint32_t word) {
  buf[0] = QS_LINK_MAGIC0;
  buf[1] = QS_LINK_MAGIC1;
  buf[2] = (uint8_t)QS_LINK_VERSION;
  buf[3] = (uint8_t)type;
  put_u32(buf + 4, word);
}

int qs_link_init(void) { return sodium_init() < 0 ? QS_LINK_E_CRYPTO : QS_LINK_OK; }

int qs_link_session_id(const uint8_t key[QS_LINK_KEY_BYTES],
                       const uint8_t nonce_m[QS_LINK_NONCE_BYTES],
                       const uint8_t nonce_o[QS_LINK_NONCE_BYTES], uint64_t* session_id) {
  uint8_t full[crypto_auth_hmacsha256_BYTES];
  crypto_auth_hmacsha256_state st;
  if (!key || !nonce_m || !nonce_o || !session_id) return QS_LINK_E_ARG;
  crypto_auth_hmacsha256_init(&st, key, QS_LINK_KEY_BYTES);
  crypto_auth_hmacsha256_update(&st, (const unsigned char*)kSessionLabel, SESSION_LABEL_LEN);
  crypto_auth_hmacsha256_update(&st, nonce_m, QS_LINK_NONCE_BYTES);
  crypto_auth_hmacsha256_update(&st, nonce_o, QS_LINK_NONCE_BYTES);
  crypto_auth_hmacsha256_final(&st, full);
  *session_id = get_u64(full);
  sodium_memzero(full, sizeof full);
  sodium_memzero(&st, sizeof st);
  return QS_LINK_OK;
}

int qs_link_encode_hello(uint8_t* buf, size_t cap, const uint8_t key[QS_LINK_KEY_BYTES],
                         const uint8_t nonce_m[QS_LINK_NONCE_BYTES]) {
  if (!buf || !key || !nonce_m || cap < QS_LINK_HELLO_SIZE) return QS_LINK_E_ARG;
  put_header(buf, QS_LINK_TYPE_HELLO, 0u);
  memcpy(buf + 8, nonce_m, QS_LINK_NONCE_BYTES);
  compute_tag(key, buf, 24u, buf + 24);
  return QS_LINK_HELLO_SIZE;
}

int qs_link_encode_hello_ack(uint8_t* buf, size_t cap, const uint8_t key[QS_LINK_KEY_BYTES],
                             const uint8_t nonce_m[QS_LINK_NONCE_BYTES],
                             const uint8_t nonce_o[QS_LINK_NONCE_BYTES]) {
  uint64_t sid;
  if (!buf || !key || !nonce_m || !nonce_o || cap < QS_LINK_HELLO_ACK_SIZE) return QS_LINK_E_ARG;
  (void)qs_link_session_id(key, nonce_m, nonce_o, &sid);
  put_header(buf, QS_LINK_TYPE_HELLO_ACK, 0u);
  put_u64(buf + 8, sid);
  memcpy(buf + 16, nonce_m, QS_LINK_NONCE_BYTES);
  memcpy(buf + 32, nonce_o, QS_LINK_NONCE_BYTES);
  compute_tag(key, buf, 48u, buf + 48);
  return QS_LINK_HELLO_ACK_SIZE;
}

int qs_link_encode_data(uint8_t* buf, size_t cap, const uint8_t key[QS_LINK_KEY_BYTES],
                        const qs_link_packet_t* p) {
  unsigned i;
  if (!buf || !key || !p || cap < QS_LINK_COMMAND_SIZE) return QS_LINK_E_ARG;
  if (p->type != QS_LINK_TYPE_COMMAND && p->type != QS_LINK_TYPE_FEEDBACK) return QS_LINK_E_ARG;
  put_header(buf, p->type, p->type == QS_LINK_TYPE_FEEDBACK ? p->status : 0u);
  put_u64(buf + 8, p->session_id);
  put_u64(buf + 16, p->seq);
  put_u64(buf + 24, p->t_send_ns);
  put_u64(buf + 32, p->t_echo_ns);
  for (i = 0; i < 3u; ++i) put_f64(buf + 40 + 8u * i, p->v[i]);
  compute_tag(key, buf, 64u, buf + 64);
  return QS_LINK_COMMAND_SIZE;
}

qs_link_reason qs_link_parse(const uint8_t key[QS_LINK_KEY_BYTES], const uint8_t* pkt,
                             size_t len, unsigned type_mask, qs_link_packet_t* out) {
  uint8_t tag[QS_LINK_TAG_BYTES];
  unsigned type, i;
  size_t size;
  int tag_ok;
  uint64_t sid;
  if (!out) return QS_LINK_E_ARG;
  memset(out, 0, sizeof *out);
  if (!key || (!pkt && len > 0)) return QS_LINK_E_ARG;
  /* 1-5: framing, cheapest first; nothing beyond the header is read before the tag. */
  if (len < 4u) return QS_LINK_E_TRUNCATED;
  if (pkt[0] != QS_LINK_MAGIC0 || pkt[1] != QS_LINK_MAGIC1) return QS_LINK_E_MAGIC;
  if (pkt[2] != QS_LINK_VERSION) return QS_LINK_E_VERSION;
  type = pkt[3];
  size = type_size(type);
  if (size == 0u || type > 31u || !(type_mask & QS_LINK_TYPE_BIT(type))) return QS_LINK_E_TYPE;
  if (len < size) return QS_LINK_E_TRUNCATED;
  if (len > size) return QS_LINK_E_OVERSIZED;
  /* 6: authentication (constant-time comparison). */
  compute_tag(key, pkt, size - QS_LINK_TAG_BYTES, tag);
  tag_ok = sodium_memcmp(tag, pkt + size - QS_LINK_TAG_BYTES, QS_LINK_TAG_BYTES) == 0;
  if (!tag_ok) return QS_LINK_E_TAG;
  /* 7: fields of the authentic packet. */
  out->type = type;
  switch (type) {
    case QS_LINK_TYPE_HELLO:
      if (get_u32(pkt + 4) != 0u) goto malformed;
      memcpy(out->nonce_m, pkt + 8, QS_LINK_NONCE_BYTES);
      break;
    case QS_LINK_TYPE_HELLO_ACK:
      if (get_u32(pkt + 4) != 0u) goto malformed;
      out->session_id = get_u64(pkt + 8);
      memcpy(out->nonce_m, pkt + 16, QS_LINK_NONCE_BYTES);
      memcpy(out->nonce_o, pkt + 32, QS_LINK_NONCE_BYTES);
      (void)qs_link_session_id(key, out->nonce_m, out->nonce_o, &sid);
      if (sid != out->session_id) goto malformed;
      break;
    default: /* COMMAND, FEEDBACK */
      out->status = get_u32(pkt + 4);
      if (type == QS_LINK_TYPE_COMMAND ? out->status != 0u
                                       : (out->status & ~QS_LINK_STATUS_MASK) != 0u)
        goto malformed;
      out->session_id = get_u64(pkt + 8);
      out->seq = get_u64(pkt + 16);
      out->t_send_ns = get_u64(pkt + 24);
      out->t_echo_ns = get_u64(pkt + 32);
      if (out->seq == 0u) goto malformed;
      for (i = 0; i < 3u; ++i) {
        out->v[i] = get_f64(pkt + 40 + 8u * i);
        if (!isfinite(out->v[i])) goto malformed;
      }
      break;
  }
  return QS_LINK_OK;
malformed:
  memset(out, 0, sizeof *out);
  return QS_LINK_E_MALFORMED;
}

void qs_link_window_reset(qs_link_window_t* w) {
  if (w) {
    w->top = 0u;
    w->bitmap = 0u;
  }
}

qs_link_reason qs_link_window_check(const qs_link_window_t* w, uint64_t seq) {
  uint64_t d;
  if (!w) return QS_LINK_E_ARG;
  if (seq > w->top) return QS_LINK_OK;
  d = w->top - seq;
  if (d >= QS_LINK_WINDOW_BITS) return QS_LINK_E_TOO_OLD;
  return ((w->bitmap >> d) & 1u) ? QS_LINK_E_REPLAY : QS_LINK_OK;
}

int qs_link_window_update(qs_link_window_t* w, uint64_t seq) {
  uint64_t d;
  if (!w) return 0;
  if (seq > w->top) {
    d = seq - w->top;
    w->bitmap = (d >= QS_LINK_WINDOW_BITS) ? 0u : (w->bitmap << d);
    w->bitmap |= 1u;
    w->top = seq;
    return 1;
  }
  d = w->top - seq;
  if (d < QS_LINK_WINDOW_BITS) w->bitmap |= (uint64_t)1u << d;
  return 0;
}

int qs_link_endpoint_init(qs_link_endpoint_t* e, const uint8_t key[QS_LINK_KEY_BYTES]) {
  if (!e || !key) return QS_LINK_E_ARG;
  memset(e, 0, sizeof *e);
  memcpy(e->key, key, QS_LINK_KEY_BYTES);
  return QS_LINK_OK;
}

static int count(qs_link_endpoint_t* e, int reason) {
  if (reason >= 0 && reason < QS_LINK_REASON_COUNT && e->counters[reason] != UINT32_MAX)
    e->counters[reason]++;
  return reason;
}

static void start_session(qs_link_endpoint_t* e, uint64_t sid) {
  e->has_session = 1;
  e->session_id = sid;
  qs_link_window_reset(&e->rx);
  e->tx_seq = 0u;
  e->has_pending = 0;
}

/* Window check and update of a data packet of the current session. */
static int accept_data(qs_link_endpoint_t* e, qs_link_packet_t* out) {
  int r = qs_link_window_check(&e->rx, out->seq);
  if (r != QS_LINK_OK) {
    memset(out, 0, sizeof *out);
    return count(e, r);
  }
  out->newest = qs_link_window_update(&e->rx, out->seq);
  return count(e, QS_LINK_OK);
}

int qs_link_onboard_receive(qs_link_endpoint_t* e, const uint8_t* pkt, size_t len,
                            const uint8_t* nonce_o, qs_link_packet_t* out, uint8_t* reply,
                            size_t reply_cap, size_t* reply_len) {
  uint8_t nonce[QS_LINK_NONCE_BYTES];
  int r;
  if (!e || !out || !reply_len) return QS_LINK_E_ARG;
  *reply_len = 0u;
  r = qs_link_parse(e->key, pkt, len,
                    QS_LINK_TYPE_BIT(QS_LINK_TYPE_HELLO) | QS_LINK_TYPE_BIT(QS_LINK_TYPE_COMMAND),
                    out);
  if (r < 0) return r;
  if (r != QS_LINK_OK) return count(e, r);
  if (out->type == QS_LINK_TYPE_HELLO) {
    uint64_t sid;
    if (!reply || reply_cap < QS_LINK_HELLO_ACK_SIZE) return QS_LINK_E_ARG;
    if (e->has_answered &&
        memcmp(e->answered_nonce_m, out->nonce_m, sizeof e->answered_nonce_m) == 0) {
      memcpy(nonce, e->answered_nonce_o, sizeof nonce); /* a copy: the same answer */
    } else {
      if (nonce_o) {
        memcpy(nonce, nonce_o, sizeof nonce);
      } else {
        randombytes_buf(nonce, sizeof nonce);
      }
      memcpy(e->answered_nonce_m, out->nonce_m, sizeof e->answered_nonce_m);
      memcpy(e->answered_nonce_o, nonce, sizeof e->answered_nonce_o);
      e->has_answered = 1;
    }
    (void)qs_link_encode_hello_ack(reply, reply_cap, e->key, out->nonce_m, nonce);
    (void)qs_link_session_id(e->key, out->nonce_m, nonce, &sid);
    if (!(e->has_session && sid == e->session_id)) { /* else: a copy of the current one's */
      e->pending_session_id = sid;
      e->has_pending = 1;
    }
    memcpy(out->nonce_o, nonce, sizeof nonce);
    out->session_id = sid;
    *reply_len = QS_LINK_HELLO_ACK_SIZE;
    return count(e, QS_LINK_OK);
  }
  /* COMMAND */
  if (e->has_session && out->session_id == e->session_id) return accept_data(e, out);
  if (e->has_pending && out->session_id == e->pending_session_id) {
    start_session(e, out->session_id);
    return accept_data(e, out);
  }
  r = (e->has_session || e->has_pending) ? QS_LINK_E_OLD_SESSION : QS_LINK_E_NO_SESSION;
  memset(out, 0, sizeof *out);
  return count(e, r);
}

static int send_data(qs_link_endpoint_t* e, uint8_t* buf, size_t cap, unsigned type,
                     uint64_t t_send_ns, uint64_t t_echo_ns, uint32_t status, const double v[3]) {
  qs_link_packet_t p;
  unsigned i;
  if (!e || !buf || !v || cap < QS_LINK_COMMAND_SIZE) return QS_LINK_E_ARG;
  if (!e->has_session || e->tx_seq == UINT64_MAX) return QS_LINK_E_STATE;
  /* Refused before a sequence number is used: the receiver drops a non-finite value as
   * malformed (x - x is NaN for an infinite or NaN x). */
  for (i = 0; i < 3u; ++i) {
    if (!(v[i] - v[i] == 0.0)) return QS_LINK_E_ARG;
  }
  memset(&p, 0, sizeof p);
  p.type = type;
  p.status = status;
  p.session_id = e->session_id;
  p.seq = e->tx_seq + 1u;
  p.t_send_ns = t_send_ns;
  p.t_echo_ns = t_echo_ns;
  for (i = 0; i < 3u; ++i) p.v[i] = v[i];
  e->tx_seq = p.seq;
  return qs_link_encode_data(buf, cap, e->key, &p);
}

int qs_link_onboard_feedback(qs_link_endpoint_t* e, uint8_t* buf, size_t cap,
                             uint64_t t_send_ns, uint64_t t_echo_ns, uint32_t status,
                             const double y[3]) {
  if ((status & ~QS_LINK_STATUS_MASK) != 0u) return QS_LINK_E_ARG;
  return send_data(e, buf, cap, QS_LINK_TYPE_FEEDBACK, t_send_ns, t_echo_ns, status, y);
}

int qs_link_master_command(qs_link_endpoint_t* e, uint8_t* buf, size_t cap, uint64_t t_send_ns,
                           uint64_t t_echo_ns, const double q[3]) {
  return send_data(e, buf, cap, QS_LINK_TYPE_COMMAND, t_send_ns, t_echo_ns, 0u, q);
}

int qs_link_master_hello(qs_link_endpoint_t* e, uint8_t* buf, size_t cap,
                         const uint8_t* nonce_m) {
  if (!e || !buf || cap < QS_LINK_HELLO_SIZE) return QS_LINK_E_ARG;
  if (nonce_m) {
    memcpy(e->pending_nonce, nonce_m, QS_LINK_NONCE_BYTES);
  } else {
    randombytes_buf(e->pending_nonce, QS_LINK_NONCE_BYTES);
  }
  e->has_pending = 1;
  return qs_link_encode_hello(buf, cap, e->key, e->pending_nonce);
}

int qs_link_master_receive(qs_link_endpoint_t* e, const uint8_t* pkt, size_t len,
                           qs_link_packet_t* out) {
  int r;
  if (!e || !out) return QS_LINK_E_ARG;
  r = qs_link_parse(e->key, pkt, len,
                    QS_LINK_TYPE_BIT(QS_LINK_TYPE_HELLO_ACK) |
                        QS_LINK_TYPE_BIT(QS_LINK_TYPE_FEEDBACK),
                    out);
  if (r < 0) return r;
  if (r != QS_LINK_OK) return count(e, r);
  if (out->type == QS_LINK_TYPE_HELLO_ACK) {
    if (!e->has_pending ||
        sodium_memcmp(out->nonce_m, e->pending_nonce, QS_LINK_NONCE_BYTES) != 0) {
      memset(out, 0, sizeof *out);
      return count(e, QS_LINK_E_UNSOLICITED);
    }
    start_session(e, out->session_id);
    return count(e, QS_LINK_OK);
  }
  if (e->has_session && out->session_id == e->session_id) return accept_data(e, out);
  r = e->has_session ? QS_LINK_E_OLD_SESSION : QS_LINK_E_NO_SESSION;
  memset(out, 0, sizeof *out);
  return count(e, r);
}

const char* qs_link_reason_string(int reason) {
  static const char* const names[QS_LINK_REASON_COUNT] = {
      "ok",        "truncated", "oversized",   "bad_magic",   "bad_version",
      "bad_type",  "bad_tag",   "malformed",   "no_session",  "old_session",
      "replay",    "too_old",   "unsolicited"};
  if (reason < 0 || reason >= QS_LINK_REASON_COUNT) return "?";
  return names[reason];
}
