/* ${prefix}.c: the C API of ${prefix}.h around the CasADi-generated ${casadi}.c. */
#include "${prefix}.h"
#include "${casadi}.h"

#define ${PREFIX}_MAX(a, b) ((a) > (b) ? (a) : (b))
/* +1: C has no zero-length arrays. */
#define ${PREFIX}_SZ_ARG (${PREFIX}_MAX(${casadi}_step_SZ_ARG, ${casadi}_init_SZ_ARG) + 1)
#define ${PREFIX}_SZ_RES (${PREFIX}_MAX(${casadi}_step_SZ_RES, ${casadi}_init_SZ_RES) + 1)
#define ${PREFIX}_SZ_IW (${PREFIX}_MAX(${casadi}_step_SZ_IW, ${casadi}_init_SZ_IW) + 1)
#define ${PREFIX}_SZ_W (${PREFIX}_MAX(${casadi}_step_SZ_W, ${casadi}_init_SZ_W) + 1)

/* CasADi's scratch space: static, so no allocation and no stack surprise on a
   microcontroller (and therefore not reentrant, see ${prefix}.h). */
static const casadi_real *arg[${PREFIX}_SZ_ARG];
static casadi_real *res[${PREFIX}_SZ_RES];
static casadi_int iw[${PREFIX}_SZ_IW];
static casadi_real w[${PREFIX}_SZ_W];

void ${prefix}_init(${prefix}_memory *memory, const double measurement[${PREFIX}_N_MEASUREMENT]) {
    casadi_real in_measurement[${PREFIX}_N_MEASUREMENT], out_memory[${PREFIX}_N_MEMORY];
    int i;
    for (i = 0; i < ${PREFIX}_N_MEASUREMENT; ++i) in_measurement[i] = measurement[i];
    arg[0] = in_measurement;
    res[0] = out_memory;
    memory->status = ${casadi}_init(arg, res, iw, w, 0);
    for (i = 0; i < ${PREFIX}_N_MEMORY; ++i) memory->memory[i] = out_memory[i];
${inner_init}}

double ${prefix}_step(${prefix}_memory *memory, const double measurement[${PREFIX}_N_MEASUREMENT],
${indent}${reference_arg}) {
    casadi_real in_memory[${PREFIX}_N_MEMORY], in_measurement[${PREFIX}_N_MEASUREMENT];
    casadi_real in_reference[${PREFIX}_PREVIEW], out_memory[${PREFIX}_N_MEMORY];
    casadi_real out_voltage = 0;
${inner_decl}    int i;
    for (i = 0; i < ${PREFIX}_N_MEMORY; ++i) in_memory[i] = memory->memory[i];
    for (i = 0; i < ${PREFIX}_N_MEASUREMENT; ++i) in_measurement[i] = measurement[i];
${reference_copy}
    arg[0] = in_memory;
    arg[1] = in_measurement;
    arg[2] = in_reference;
    res[0] = &out_voltage;
    res[1] = out_memory;
${inner_res}    memory->status = ${casadi}_step(arg, res, iw, w, 0);
    if (memory->status != 0) return 0.0;
    for (i = 0; i < ${PREFIX}_N_MEMORY; ++i) memory->memory[i] = out_memory[i];
${inner_store}    return out_voltage;
}
