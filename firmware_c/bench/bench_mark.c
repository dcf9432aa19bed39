/*
 * bench_mark.c -- the marker of the instruction bench (bench/bench_main.c).
 *
 * bench/qs_icount.c (a QEMU TCG plugin) snapshots its executed-instruction counter each
 * time the first instruction of bench_mark() executes.  Kept in its own translation unit
 * so the compiler of bench_main.c cannot see that it is empty (it stays a real call that
 * the code under measurement cannot be moved across).
 *
 * bench_known10(): exactly 9 instructions (8 NOPs and the return); with the calling BL,
 * 10 instructions: the bench's self-test of the counting.
 */
void bench_mark(void);
void bench_known10(void);

__attribute__((noinline)) void bench_mark(void) { __asm volatile("" ::: "memory"); }

__attribute__((naked, noinline)) void bench_known10(void) {
  __asm volatile(
      "nop\n\tnop\n\tnop\n\tnop\n\t"
      "nop\n\tnop\n\tnop\n\tnop\n\t"
      "bx lr\n\t");
}
