/* ${name}_libm_extra.h: functions CasADi's code calls that are not in the C
 * library (${missing}), as CasADi computes them. */
#ifndef ${guard}
#define ${guard}
#include <math.h>

${body}
#endif
