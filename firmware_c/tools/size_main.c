/*
 * size_main.c -- main() of the image that `make -C firmware_c size` measures.  Never run.
 *
 * The image is runtime + generated float code + pil/startup.c linked with --gc-sections and
 * -Wl,-u,NAME for every public function of qs_runtime.h (mk/size.mk lists them with
 * tools/stack_report.py --list-public): ld keeps the sections of symbols named with -u, so
 * what remains is what a flight image that uses the whole API contains, and nothing else.
 */
int main(void);

int main(void) { return 0; }
