/* C/OpenMP baseline for experiments/bench_gather.py: the textbook dipole
 * gather out[i] = sum_j w_j Rd(|x_i - x_j|) (Jensen et al. 2001, constants
 * c = alpha'/4pi, z_r, z_v, sigma_tr precomputed), one OpenMP thread team over
 * the queries, the sample loop left to the compiler's vectoriser.
 *
 * Usage: _gather_baseline DIR N M REPEAT   (reads DIR/{q,s,w}.bin as REAL
 * arrays written by the benchmark, writes DIR/out.bin, prints the best wall
 * time of REPEAT runs in seconds). REAL is float unless -DREAL_DOUBLE.
 * Built by the benchmark with gcc -O3 -march=native -ffast-math -fopenmp
 * (the "hand-written C/OpenMP loop" of issue 7) and again with
 * -mprefer-vector-width=256 (shared/reference/jax-cpu.md: GCC otherwise
 * prefers 128-bit vectors on Zen 1). An executable, not a shared object, so
 * -ffast-math's FTZ/DAZ setting never reaches the Python process.
 */
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>

#ifdef REAL_DOUBLE
typedef double real;
#define EXP exp
#define SQRT sqrt
#else
typedef float real;
#define EXP expf
#define SQRT sqrtf
#endif

static real *load(const char *dir, const char *name, size_t n) {
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "rb");
    if (!f) { perror(path); exit(2); }
    real *a = malloc(n * sizeof(real));
    if (fread(a, sizeof(real), n, f) != n) { fprintf(stderr, "%s: short read\n", path); exit(2); }
    fclose(f);
    return a;
}

int main(int argc, char **argv) {
    if (argc != 9) {
        fprintf(stderr, "usage: %s DIR N M REPEAT c zr zv sigma_tr\n", argv[0]);
        return 2;
    }
    const char *dir = argv[1];
    size_t n = strtoul(argv[2], 0, 10), m = strtoul(argv[3], 0, 10);
    int repeat = atoi(argv[4]);
    const real c = (real)atof(argv[5]), zr = (real)atof(argv[6]), zv = (real)atof(argv[7]), st = (real)atof(argv[8]);
    real *q = load(dir, "q.bin", 3 * n), *s = load(dir, "s.bin", 3 * m), *w = load(dir, "w.bin", m);
    real *sx = malloc(m * sizeof(real)), *sy = malloc(m * sizeof(real)), *sz = malloc(m * sizeof(real));
    for (size_t j = 0; j < m; j++) { sx[j] = s[3 * j]; sy[j] = s[3 * j + 1]; sz[j] = s[3 * j + 2]; }
    real *out = malloc(n * sizeof(real));
    const real zr2 = zr * zr, zv2 = zv * zv;
    double best = 1e300;
    for (int rep = 0; rep < repeat; rep++) {
        double t0 = omp_get_wtime();
#pragma omp parallel for schedule(static)
        for (size_t i = 0; i < n; i++) {
            const real qx = q[3 * i], qy = q[3 * i + 1], qz = q[3 * i + 2];
            real acc = 0;
            for (size_t j = 0; j < m; j++) {
                const real dx = qx - sx[j], dy = qy - sy[j], dz = qz - sz[j];
                const real r2 = dx * dx + dy * dy + dz * dz;
                const real dr = SQRT(r2 + zr2), dv = SQRT(r2 + zv2);
                const real rd = zr * (1 + st * dr) * EXP(-st * dr) / (dr * dr * dr)
                              + zv * (1 + st * dv) * EXP(-st * dv) / (dv * dv * dv);
                acc += w[j] * rd;
            }
            out[i] = c * acc;
        }
        double t = omp_get_wtime() - t0;
        if (t < best) best = t;
    }
    char path[4096];
    snprintf(path, sizeof path, "%s/out.bin", dir);
    FILE *f = fopen(path, "wb");
    fwrite(out, sizeof(real), n, f);
    fclose(f);
    printf("%.9f %d\n", best, omp_get_max_threads());
    return 0;
}
