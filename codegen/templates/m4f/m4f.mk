# m4f.mk -- the @PREFIX@ controller for a Cortex-M4F (auvsym @AUVSYM_VERSION@), in @PRECISION@ precision:
#   make -f m4f.mk            builds m4f_bench.elf and m4f_heapcheck.elf
#   make -f m4f.mk run        runs the bench on QEMU's mps2-an386 (instructions counted: -icount shift=0)
# A firmware project takes @PREFIX@.c, @PREFIX@.h, @PREFIX@_api.c and @PREFIX@_api.h with these flags.
ARMCC ?= arm-none-eabi-gcc
ARCH = @M4F_ARCH@
CFLAGS = @M4F_CFLAGS@
LDFLAGS = @M4F_LDFLAGS@
OBJS = @PREFIX@.o @PREFIX@_api.o

all: m4f_bench.elf m4f_heapcheck.elf

@PREFIX@.o: @PREFIX@.c @PREFIX@.h
	$(ARMCC) $(CFLAGS) -Wno-unused-parameter -c @PREFIX@.c -o $@

@PREFIX@_api.o: @PREFIX@_api.c @PREFIX@_api.h @PREFIX@.h
	$(ARMCC) $(CFLAGS) -c @PREFIX@_api.c -o $@

m4f_%.o: m4f_%.c @PREFIX@_api.h
	$(ARMCC) $(CFLAGS) -c $< -o $@

m4f_bench.elf: m4f_bench.o m4f_startup.o $(OBJS) m4f_link.ld
	$(ARMCC) $(LDFLAGS) m4f_bench.o m4f_startup.o $(OBJS) -lm -o $@

m4f_heapcheck.elf: m4f_heapcheck.o m4f_startup.o $(OBJS) m4f_link.ld
	$(ARMCC) $(LDFLAGS) m4f_heapcheck.o m4f_startup.o $(OBJS) -lm -o $@

run: m4f_bench.elf
	@QEMU_COMMAND@ m4f_bench.elf

clean:
	rm -f *.o *.su *.elf

.PHONY: all run clean
