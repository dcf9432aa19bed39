/*
 * qs_link_cli.c -- line-oriented driver of qs_link for tests/protocol_test.py (shared
 * vectors, tests/link_vectors.json).  One command per stdin line, one answer line each.
 * Hex strings are lower-case bytes, "-" is the empty string; integers decimal; doubles in
 * any strtod form (printed %.17g, exact round trip).
 *
 *   session KEY NM NO                        -> session SID
 *   hello KEY NM                             -> HEX
 *   ack KEY NM NO                            -> HEX
 *   data KEY TYPE SID SEQ TSEND TECHO STATUS V0 V1 V2 -> HEX
 *   parse KEY MASK HEX                       -> PACKET
 *   endpoint KEY                             -> ok        (resets the onboard and master)
 *   orx HEX [NONCE_O]                        -> PACKET reply=HEX   (onboard receive)
 *   mrx HEX                                  -> PACKET             (master receive)
 *   mhello NM                                -> HEX
 *   mcmd TSEND TECHO Q0 Q1 Q2                -> HEX | error N
 *   ofb TSEND TECHO STATUS Y0 Y1 Y2          -> HEX | error N
 *   counters onboard|master                  -> c0 c1 ... c12
 * PACKET: REASON type=T status=S session=SID seq=N t_send=N t_echo=N v=A,B,C nonce_m=HEX
 *         nonce_o=HEX newest=N
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "qs_link.h"

#define LINE_MAX_CHARS 8192
#define BUF_MAX 2048

static int parse_hex(const char* s, uint8_t* out, size_t cap, size_t* n) {
  size_t len, i;
  if (strcmp(s, "-") == 0) {
    *n = 0;
    return 1;
  }
  len = strlen(s);
  if (len % 2u != 0u || len / 2u > cap) return 0;
  for (i = 0; i < len / 2u; ++i) {
    unsigned v;
    if (sscanf(s + 2u * i, "%2x", &v) != 1) return 0;
    out[i] = (uint8_t)v;
  }
  *n = len / 2u;
  return 1;
}

static void print_hex(const uint8_t* p, size_t n) {
  size_t i;
  if (n == 0u) fputs("-", stdout);
  for (i = 0; i < n; ++i) printf("%02x", p[i]);
}

static uint64_t u64(const char* s) { return s ? strtoull(s, NULL, 10) : 0u; }
static double f64(const char* s) { return s ? strtod(s, NULL) : 0.0; }

static void print_packet(int r, const qs_link_packet_t* p) {
  printf("%s type=%u status=%lu session=%llu seq=%llu t_send=%llu t_echo=%llu v=%.17g,%.17g,%.17g",
         qs_link_reason_string(r), p->type, (unsigned long)p->status,
         (unsigned long long)p->session_id, (unsigned long long)p->seq,
         (unsigned long long)p->t_send_ns, (unsigned long long)p->t_echo_ns, p->v[0], p->v[1],
         p->v[2]);
  fputs(" nonce_m=", stdout);
  print_hex(p->nonce_m, QS_LINK_NONCE_BYTES);
  fputs(" nonce_o=", stdout);
  print_hex(p->nonce_o, QS_LINK_NONCE_BYTES);
  printf(" newest=%d", p->newest);
}

static void print_size_or_error(const uint8_t* buf, int n) {
  if (n < 0) {
    printf("error %d", n);
  } else {
    print_hex(buf, (size_t)n);
  }
}

int main(void) {
  static char line[LINE_MAX_CHARS];
  static uint8_t key[QS_LINK_KEY_BYTES], a[BUF_MAX], b[BUF_MAX], buf[BUF_MAX];
  static qs_link_endpoint_t onboard, master;
  size_t na, nb, kn;
  if (qs_link_init() != QS_LINK_OK) {
    fputs("sodium_init failed\n", stderr);
    return 2;
  }
  while (fgets(line, sizeof line, stdin)) {
    char* argv[16];
    int argc = 0;
    char* tok = strtok(line, " \t\r\n");
    while (tok && argc < 16) {
      argv[argc++] = tok;
      tok = strtok(NULL, " \t\r\n");
    }
    if (argc == 0) continue;
#define ARG(i) ((i) < argc ? argv[i] : NULL)
#define KEY_OK(i) (ARG(i) && parse_hex(argv[i], key, sizeof key, &kn) && kn == sizeof key)
#define HEX_OK(i, dst, n) (ARG(i) && parse_hex(argv[i], dst, sizeof dst, &n))
    if (strcmp(argv[0], "session") == 0 && KEY_OK(1) && HEX_OK(2, a, na) && HEX_OK(3, b, nb) &&
        na == QS_LINK_NONCE_BYTES && nb == QS_LINK_NONCE_BYTES) {
      uint64_t sid = 0;
      (void)qs_link_session_id(key, a, b, &sid);
      printf("session %llu", (unsigned long long)sid);
    } else if (strcmp(argv[0], "hello") == 0 && KEY_OK(1) && HEX_OK(2, a, na) &&
               na == QS_LINK_NONCE_BYTES) {
      print_size_or_error(buf, qs_link_encode_hello(buf, sizeof buf, key, a));
    } else if (strcmp(argv[0], "ack") == 0 && KEY_OK(1) && HEX_OK(2, a, na) &&
               HEX_OK(3, b, nb) && na == QS_LINK_NONCE_BYTES && nb == QS_LINK_NONCE_BYTES) {
      print_size_or_error(buf, qs_link_encode_hello_ack(buf, sizeof buf, key, a, b));
    } else if (strcmp(argv[0], "data") == 0 && KEY_OK(1) && argc == 11) {
      qs_link_packet_t p;
      memset(&p, 0, sizeof p);
      p.type = (unsigned)u64(argv[2]);
      p.session_id = u64(argv[3]);
      p.seq = u64(argv[4]);
      p.t_send_ns = u64(argv[5]);
      p.t_echo_ns = u64(argv[6]);
      p.status = (uint32_t)u64(argv[7]);
      p.v[0] = f64(argv[8]);
      p.v[1] = f64(argv[9]);
      p.v[2] = f64(argv[10]);
      print_size_or_error(buf, qs_link_encode_data(buf, sizeof buf, key, &p));
    } else if (strcmp(argv[0], "parse") == 0 && KEY_OK(1) && ARG(2) && HEX_OK(3, a, na)) {
      qs_link_packet_t p;
      int r = qs_link_parse(key, a, na, (unsigned)u64(argv[2]), &p);
      print_packet(r, &p);
    } else if (strcmp(argv[0], "endpoint") == 0 && KEY_OK(1)) {
      (void)qs_link_endpoint_init(&onboard, key);
      (void)qs_link_endpoint_init(&master, key);
      fputs("ok", stdout);
    } else if (strcmp(argv[0], "orx") == 0 && HEX_OK(1, a, na)) {
      qs_link_packet_t p;
      size_t reply_len = 0;
      const uint8_t* nonce = NULL;
      int r;
      if (ARG(2) && HEX_OK(2, b, nb) && nb == QS_LINK_NONCE_BYTES) nonce = b;
      r = qs_link_onboard_receive(&onboard, a, na, nonce, &p, buf, sizeof buf, &reply_len);
      print_packet(r, &p);
      fputs(" reply=", stdout);
      print_hex(buf, reply_len);
    } else if (strcmp(argv[0], "mrx") == 0 && HEX_OK(1, a, na)) {
      qs_link_packet_t p;
      int r = qs_link_master_receive(&master, a, na, &p);
      print_packet(r, &p);
    } else if (strcmp(argv[0], "mhello") == 0 && HEX_OK(1, a, na) &&
               na == QS_LINK_NONCE_BYTES) {
      print_size_or_error(buf, qs_link_master_hello(&master, buf, sizeof buf, a));
    } else if (strcmp(argv[0], "mcmd") == 0 && argc == 6) {
      double q[3];
      q[0] = f64(argv[3]);
      q[1] = f64(argv[4]);
      q[2] = f64(argv[5]);
      print_size_or_error(buf, qs_link_master_command(&master, buf, sizeof buf, u64(argv[1]),
                                                      u64(argv[2]), q));
    } else if (strcmp(argv[0], "ofb") == 0 && argc == 7) {
      double y[3];
      y[0] = f64(argv[4]);
      y[1] = f64(argv[5]);
      y[2] = f64(argv[6]);
      print_size_or_error(buf, qs_link_onboard_feedback(&onboard, buf, sizeof buf, u64(argv[1]),
                                                        u64(argv[2]), (uint32_t)u64(argv[3]),
                                                        y));
    } else if (strcmp(argv[0], "counters") == 0 && ARG(1)) {
      const qs_link_endpoint_t* e = strcmp(argv[1], "master") == 0 ? &master : &onboard;
      int i;
      for (i = 0; i < QS_LINK_REASON_COUNT; ++i)
        printf(i ? " %lu" : "%lu", (unsigned long)e->counters[i]);
    } else {
      fputs("usage", stdout);
    }
    fputc('\n', stdout);
    fflush(stdout);
  }
  return 0;
}
