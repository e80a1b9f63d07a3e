/* ${prefix}_harness.c: example use of ${prefix}.h, and the test/benchmark driver.
 *
 * usage: ${prefix}_harness TRAJECTORY.txt [REPEATS]
 *
 * TRAJECTORY.txt: one sample per line, whitespace-separated:
 *     measurement[0..${last_measurement}]  reference[0..${last_reference}]
 * Initialises the controller with the first measurement, steps through the file and
 * prints one voltage per line (%.17g). With REPEATS > 1 it then replays the whole
 * trajectory REPEATS times and prints "time_per_step_ns <t> steps <n>" to stderr, then
 * replays it REPEATS times more timing every step on its own and prints
 * "worst_step_ns <t> p99_step_ns <t>" (the slowest single step and the 99th
 * percentile, clock reads included).
 * (The harness reads the file with malloc; the controller itself never allocates.)
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "${prefix}.h"

#define COLUMNS (${PREFIX}_N_MEASUREMENT + ${PREFIX}_PREVIEW)

static int ascending(const void *a, const void *b) {
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double seconds(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

int main(int argc, char **argv) {
    FILE *file;
    double *rows = NULL, *grown, *step_times, checksum = 0.0, start, step_start;
    size_t n = 0, capacity = 0, k;
    long repeats = argc > 2 ? atol(argv[2]) : 1, r;
    int column;
    ${prefix}_memory memory;

    if (argc < 2) {
        fprintf(stderr, "usage: %s TRAJECTORY.txt [REPEATS]\n", argv[0]);
        return 2;
    }
    file = fopen(argv[1], "r");
    if (!file) {
        perror(argv[1]);
        return 2;
    }
    for (;;) {
        if (n == capacity) {
            capacity = capacity ? 2 * capacity : 1024;
            grown = realloc(rows, capacity * COLUMNS * sizeof *rows);
            if (!grown) {
                fprintf(stderr, "out of memory\n");
                return 2;
            }
            rows = grown;
        }
        for (column = 0; column < COLUMNS; ++column)
            if (fscanf(file, "%lf", &rows[n * COLUMNS + column]) != 1) break;
        if (column == 0) break;
        if (column < COLUMNS) {
            fprintf(stderr, "%s: line %lu: expected %d numbers\n", argv[1],
                    (unsigned long)(n + 1), COLUMNS);
            return 2;
        }
        ++n;
    }
    fclose(file);
    if (n == 0) {
        fprintf(stderr, "%s: no samples\n", argv[1]);
        return 2;
    }

    ${prefix}_init(&memory, rows);
    for (k = 0; k < n; ++k) {
        const double *row = rows + k * COLUMNS;
        printf("%.17g\n", ${prefix}_step(&memory, row, ${reference}));
        if (memory.status != 0) {
            fprintf(stderr, "step %lu: status %d\n", (unsigned long)k, memory.status);
            return 1;
        }
    }

    if (repeats > 1) {
        start = seconds();
        for (r = 0; r < repeats; ++r) {
            ${prefix}_init(&memory, rows);
            for (k = 0; k < n; ++k) {
                const double *row = rows + k * COLUMNS;
                checksum += ${prefix}_step(&memory, row, ${reference});
            }
        }
        fprintf(stderr, "time_per_step_ns %.3f steps %lu checksum %.6g\n",
                1e9 * (seconds() - start) / ((double)repeats * (double)n),
                (unsigned long)(repeats * n), checksum);
        step_times = malloc((size_t)repeats * n * sizeof *step_times);
        if (!step_times) {
            fprintf(stderr, "out of memory\n");
            return 2;
        }
        for (r = 0; r < repeats; ++r) {
            ${prefix}_init(&memory, rows);
            for (k = 0; k < n; ++k) {
                const double *row = rows + k * COLUMNS;
                step_start = seconds();
                checksum += ${prefix}_step(&memory, row, ${reference});
                step_times[(size_t)r * n + k] = seconds() - step_start;
            }
        }
        qsort(step_times, (size_t)repeats * n, sizeof *step_times, ascending);
        fprintf(stderr, "worst_step_ns %.1f p99_step_ns %.1f checksum %.6g\n",
                1e9 * step_times[(size_t)repeats * n - 1],
                1e9 * step_times[(size_t)(0.99 * (double)(repeats * n - 1))], checksum);
        free(step_times);
    }
    free(rows);
    return 0;
}
