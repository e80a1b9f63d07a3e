# ${prefix}: example harness (see ${prefix}_harness.c)
${needs}all: ${prefix}_harness
${prefix}_harness: ${sources} ${prefix}.h ${prefix}_casadi.h
	$$(CC) $$(CFLAGS)${includes} -o $$@ ${sources}${links} -lm
