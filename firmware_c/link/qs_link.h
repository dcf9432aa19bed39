/*
 * qs_link.h -- quadstep Internet link: wire format, authentication, sessions, replay window.
 *
 * Hand-written C99 for Linux onboard computers and masters.  No malloc, no globals (the
 * only global state is libsodium's, initialised by qs_link_init()).  Byte-by-byte layout,
 * handshake and rejection order: docs/protocol.md.  Python twin: teleop/protocol.py; both
 * are checked against tests/link_vectors.json.
 *
 * Cryptography: libsodium's HMAC-SHA256 (crypto_auth_hmacsha256_*), tags truncated to
 * QS_LINK_TAG_BYTES, compared in constant time (sodium_memcmp); nonces from
 * randombytes_buf.  Nothing hand-written.
 */
#ifndef QS_LINK_H
#define QS_LINK_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ---- constants (docs/protocol.md) ---------------------------------------------------- */
#define QS_LINK_MAGIC0 0x51u /* 'Q' */
#define QS_LINK_MAGIC1 0x53u /* 'S' */
#define QS_LINK_VERSION 1u
#define QS_LINK_KEY_BYTES 32   /* pre-shared key */
#define QS_LINK_TAG_BYTES 16   /* HMAC-SHA256 truncated to its first 16 bytes */
#define QS_LINK_NONCE_BYTES 16 /* handshake nonces */

#define QS_LINK_TYPE_HELLO 1u     /* master -> onboard: nonce_m */
#define QS_LINK_TYPE_HELLO_ACK 2u /* onboard -> master: nonce_m, nonce_o, session id */
#define QS_LINK_TYPE_COMMAND 3u   /* master -> onboard: q(k) */
#define QS_LINK_TYPE_FEEDBACK 4u  /* onboard -> master: y(k), status word */
#define QS_LINK_TYPE_BIT(t) (1u << (t))

#define QS_LINK_HELLO_SIZE 40
#define QS_LINK_HELLO_ACK_SIZE 64
#define QS_LINK_COMMAND_SIZE 80
#define QS_LINK_FEEDBACK_SIZE 80
#define QS_LINK_MAX_SIZE 80 /* receive into >= QS_LINK_MAX_SIZE + 1 bytes to see oversize */

/** Status bits a FEEDBACK may carry: the QS_FLAG_* bits 0..12 of qs_runtime.h (checked
 *  against it by tests/protocol_test.py); any other bit set is QS_LINK_E_MALFORMED.  Later
 *  flags (QS_FLAG_COMMAND_LIMITED, bit 13; QS_FLAG_VP_MOVE_REFUSED, bit 14) are not part of
 *  version 1: pass out.flags & QS_LINK_STATUS_MASK to qs_link_onboard_feedback. */
#define QS_LINK_STATUS_MASK 0x00001FFFu

/** Replay window: the highest sequence number seen and the 63 below it. */
#define QS_LINK_WINDOW_BITS 64

/* ---- reason codes (counted per endpoint in counters[reason]) ------------------------- */
typedef int qs_link_reason;
#define QS_LINK_OK 0             /* accepted */
#define QS_LINK_E_TRUNCATED 1    /* shorter than 4 bytes or than the type's size */
#define QS_LINK_E_OVERSIZED 2    /* longer than the type's size */
#define QS_LINK_E_MAGIC 3        /* bytes 0..1 are not "QS" */
#define QS_LINK_E_VERSION 4      /* byte 2 is not QS_LINK_VERSION */
#define QS_LINK_E_TYPE 5         /* unknown type, or a type this receiver does not take */
#define QS_LINK_E_TAG 6          /* authentication tag wrong (forged or corrupted) */
#define QS_LINK_E_MALFORMED 7    /* authentic but invalid: reserved bits, seq 0, NaN/Inf ... */
#define QS_LINK_E_NO_SESSION 8   /* data packet while no session exists */
#define QS_LINK_E_OLD_SESSION 9  /* data packet of another (old) session */
#define QS_LINK_E_REPLAY 10      /* sequence number already accepted in this session */
#define QS_LINK_E_TOO_OLD 11     /* sequence number below the replay window */
#define QS_LINK_E_UNSOLICITED 12 /* HELLO_ACK that answers no pending HELLO of this master */
#define QS_LINK_REASON_COUNT 13
/* API errors (not packet verdicts, never counted). */
#define QS_LINK_E_ARG (-1)   /* NULL pointer, buffer too small, or a value not sent (a
                                non-finite q or y, a status bit outside the mask) */
#define QS_LINK_E_STATE (-2) /* no session to send in, or sequence numbers exhausted */
#define QS_LINK_E_CRYPTO (-3) /* libsodium failed (sodium_init) */

/** One decoded packet.  Fields a type does not carry are zero. */
typedef struct {
  unsigned type;
  uint32_t status;     /* FEEDBACK: status word (QS_FLAG_* bits) */
  uint64_t session_id; /* HELLO_ACK, COMMAND, FEEDBACK */
  uint64_t seq;        /* COMMAND, FEEDBACK: >= 1 */
  uint64_t t_send_ns;  /* sender's clock at sending, ns */
  uint64_t t_echo_ns;  /* t_send_ns of the newest packet the sender accepted from its peer */
  double v[3];         /* COMMAND: q(k); FEEDBACK: y(k) */
  uint8_t nonce_m[QS_LINK_NONCE_BYTES]; /* HELLO, HELLO_ACK */
  uint8_t nonce_o[QS_LINK_NONCE_BYTES]; /* HELLO_ACK */
  int newest; /* set by the endpoints: 1 if seq is above every seq accepted before */
} qs_link_packet_t;

typedef struct {
  uint64_t top;    /* highest accepted seq (0: none yet) */
  uint64_t bitmap; /* bit i set: seq top - i accepted */
} qs_link_window_t;

/* ---- stateless layer ------------------------------------------------------------------ */
/** sodium_init(); call once before anything else.  QS_LINK_OK or QS_LINK_E_CRYPTO. */
int qs_link_init(void);

/** session id = first 8 bytes (little-endian u64) of
 *  HMAC-SHA256(key, "quadstep-link-v1 session" || nonce_m || nonce_o). */
int qs_link_session_id(const uint8_t key[QS_LINK_KEY_BYTES],
                       const uint8_t nonce_m[QS_LINK_NONCE_BYTES],
                       const uint8_t nonce_o[QS_LINK_NONCE_BYTES], uint64_t* session_id);

/** Encoders: write one packet into buf (cap bytes), return its size, or a negative
 *  QS_LINK_E_* on bad arguments.  encode_data takes type COMMAND or FEEDBACK and the
 *  fields of p (type, session_id, seq, t_send_ns, t_echo_ns, v, status) as they are. */
int qs_link_encode_hello(uint8_t* buf, size_t cap, const uint8_t key[QS_LINK_KEY_BYTES],
                         const uint8_t nonce_m[QS_LINK_NONCE_BYTES]);
int qs_link_encode_hello_ack(uint8_t* buf, size_t cap, const uint8_t key[QS_LINK_KEY_BYTES],
                             const uint8_t nonce_m[QS_LINK_NONCE_BYTES],
                             const uint8_t nonce_o[QS_LINK_NONCE_BYTES]);
int qs_link_encode_data(uint8_t* buf, size_t cap, const uint8_t key[QS_LINK_KEY_BYTES],
                        const qs_link_packet_t* p);

/** Framing, authentication and field validation, in the order of docs/protocol.md; types
 *  outside type_mask (QS_LINK_TYPE_BIT()s) are QS_LINK_E_TYPE.  On QS_LINK_OK *out holds
 *  the packet; otherwise *out is zeroed.  No session or replay check. */
qs_link_reason qs_link_parse(const uint8_t key[QS_LINK_KEY_BYTES], const uint8_t* pkt,
                             size_t len, unsigned type_mask, qs_link_packet_t* out);

void qs_link_window_reset(qs_link_window_t* w);
/** QS_LINK_OK (seq new and inside or above the window), QS_LINK_E_REPLAY or
 *  QS_LINK_E_TOO_OLD; does not modify the window. */
qs_link_reason qs_link_window_check(const qs_link_window_t* w, uint64_t seq);
/** Marks seq accepted (call only after qs_link_window_check gave QS_LINK_OK); returns 1
 *  if seq became the new top. */
int qs_link_window_update(qs_link_window_t* w, uint64_t seq);

/* ---- endpoints ------------------------------------------------------------------------ */
typedef struct {
  uint8_t key[QS_LINK_KEY_BYTES];
  int has_session;
  uint64_t session_id;
  qs_link_window_t rx; /* window of the current session */
  uint64_t tx_seq;     /* last seq sent in the current session */
  int has_pending;     /* onboard: HELLO answered, session not confirmed by a COMMAND yet;
                          master: HELLO sent, no HELLO_ACK yet */
  uint64_t pending_session_id;                /* onboard */
  uint8_t pending_nonce[QS_LINK_NONCE_BYTES]; /* master: nonce_m of the HELLO sent */
  int has_answered; /* onboard: answered_* hold the last HELLO answered */
  uint8_t answered_nonce_m[QS_LINK_NONCE_BYTES]; /* onboard: its nonce_m and the nonce_o */
  uint8_t answered_nonce_o[QS_LINK_NONCE_BYTES]; /* of the answer (a copy gets the same) */
  uint32_t counters[QS_LINK_REASON_COUNT];    /* [QS_LINK_OK] = accepted */
} qs_link_endpoint_t;

int qs_link_endpoint_init(qs_link_endpoint_t* e, const uint8_t key[QS_LINK_KEY_BYTES]);

/** Onboard: one received datagram (HELLO or COMMAND accepted).  HELLO: answers with a
 *  HELLO_ACK written to reply (*reply_len its size, else 0) with nonce_o (NULL: fresh
 *  randombytes_buf nonce; non-NULL for tests) and remembers the pending session; a copy of
 *  the last HELLO answered (same nonce_m: duplicated by the network, or resent before its
 *  answer arrived) gets the same HELLO_ACK and changes nothing else.  COMMAND of
 *  the pending session: makes it current (fresh window, tx_seq 0), then the window check.
 *  Returns the verdict (counted) or a negative API error (not counted). */
int qs_link_onboard_receive(qs_link_endpoint_t* e, const uint8_t* pkt, size_t len,
                            const uint8_t* nonce_o, qs_link_packet_t* out, uint8_t* reply,
                            size_t reply_cap, size_t* reply_len);
/** Onboard: FEEDBACK y(k) with the status word in the current session (seq = ++tx_seq).
 *  status: the step's flags & QS_LINK_STATUS_MASK (another bit: QS_LINK_E_ARG).  A
 *  non-finite y: QS_LINK_E_ARG, no sequence number used (the receiver would drop it as
 *  malformed). */
int qs_link_onboard_feedback(qs_link_endpoint_t* e, uint8_t* buf, size_t cap,
                             uint64_t t_send_ns, uint64_t t_echo_ns, uint32_t status,
                             const double y[3]);

/** Master: start a (new) session: HELLO with nonce_m (NULL: fresh random nonce).  The
 *  current session, if any, stays usable until the HELLO_ACK arrives. */
int qs_link_master_hello(qs_link_endpoint_t* e, uint8_t* buf, size_t cap,
                         const uint8_t* nonce_m);
/** Master: one received datagram (HELLO_ACK or FEEDBACK accepted).  A HELLO_ACK echoing the
 *  pending nonce_m makes its session current (fresh window, tx_seq 0). */
int qs_link_master_receive(qs_link_endpoint_t* e, const uint8_t* pkt, size_t len,
                           qs_link_packet_t* out);
/** Master: COMMAND q(k) in the current session (seq = ++tx_seq).  A non-finite q:
 *  QS_LINK_E_ARG, no sequence number used (the receiver would drop it as malformed). */
int qs_link_master_command(qs_link_endpoint_t* e, uint8_t* buf, size_t cap, uint64_t t_send_ns,
                           uint64_t t_echo_ns, const double q[3]);

/** Short constant name of a reason code ("ok", "truncated", ...), "?" if unknown. */
const char* qs_link_reason_string(int reason);

#ifdef __cplusplus
}
#endif
#endif /* QS_LINK_H */
