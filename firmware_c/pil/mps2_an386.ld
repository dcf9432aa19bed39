/*
 * mps2_an386.ld -- memory map of QEMU's mps2-an386 board (ARM MPS2 FPGA image AN386,
 * Cortex-M4 with FPU) for the PIL and bench images of firmware_c.
 *
 *   0x00000000 .. 0x003fffff  ZBT SSRAM1 (4 MiB): vector table, code, rodata, .data image
 *   0x20000000 .. 0x203fffff  ZBT SSRAM2&3 (4 MiB): .data, .bss, heap, stack
 *
 * (QEMU hw/arm/mps2.c.)  The "flash" region is RAM on the board; QEMU's -kernel loads the
 * ELF's load segments there, and the reset handler (pil/startup.c) copies .data to RAM and
 * zeroes .bss as a flash-based part would.
 */
ENTRY(Reset_Handler)

MEMORY
{
  FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

STACK_SIZE = 0x10000; /* 64 KiB main stack, at the top of RAM */

SECTIONS
{
  .text :
  {
    KEEP(*(.isr_vector))
    *(.text .text.* .gnu.linkonce.t.*)
    *(.glue_7) *(.glue_7t) *(.vfp11_veneer) *(.v4_bx)
    KEEP(*(.init)) KEEP(*(.fini))
    . = ALIGN(4);
  } > FLASH

  .rodata :
  {
    *(.rodata .rodata.* .gnu.linkonce.r.*)
    . = ALIGN(4);
  } > FLASH

  .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > FLASH
  .ARM.exidx :
  {
    __exidx_start = .;
    *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    __exidx_end = .;
  } > FLASH

  .preinit_array : { PROVIDE_HIDDEN(__preinit_array_start = .); KEEP(*(.preinit_array*)); PROVIDE_HIDDEN(__preinit_array_end = .); } > FLASH
  .init_array :
  {
    PROVIDE_HIDDEN(__init_array_start = .);
    KEEP(*(SORT(.init_array.*)))
    KEEP(*(.init_array*))
    PROVIDE_HIDDEN(__init_array_end = .);
  } > FLASH
  .fini_array :
  {
    PROVIDE_HIDDEN(__fini_array_start = .);
    KEEP(*(SORT(.fini_array.*)))
    KEEP(*(.fini_array*))
    PROVIDE_HIDDEN(__fini_array_end = .);
  } > FLASH

  . = ALIGN(4);
  __etext = .;
  __data_load__ = LOADADDR(.data);

  .data : ALIGN(4)
  {
    __data_start__ = .;
    *(.data .data.* .gnu.linkonce.d.*)
    . = ALIGN(4);
    __data_end__ = .;
  } > RAM AT > FLASH

  .bss (NOLOAD) : ALIGN(4)
  {
    __bss_start__ = .;
    *(.bss .bss.* .gnu.linkonce.b.*)
    *(COMMON)
    . = ALIGN(4);
    __bss_end__ = .;
  } > RAM

  /* newlib's sbrk (librdimon) grows the heap from `end` towards the stack. */
  .heap (NOLOAD) : ALIGN(8)
  {
    end = .;
    PROVIDE(_end = .);
    __end__ = .;
    . = ORIGIN(RAM) + LENGTH(RAM) - STACK_SIZE;
    __HeapLimit = .;
  } > RAM

  .stack (NOLOAD) : ALIGN(8)
  {
    __StackLimit = .;
    . = . + STACK_SIZE;
    __StackTop = .;
  } > RAM
  PROVIDE(__stack = __StackTop);

  /DISCARD/ : { *(.ARM.attributes.discard) }
}
