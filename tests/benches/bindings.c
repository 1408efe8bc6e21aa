/*
 * Times ood_filter through the C API: `calls` steps at K uniform
 * candidates, after a warm-up; prints the per-call times in nanoseconds,
 * one per line, for the bindings benchmark.
 *
 * usage: bindings_c BUNDLE DETECTOR PLUGIN_DIR Z U_REF K CALLS
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "oodtool.h"

static size_t parse(const char *text, float *out, size_t cap) {
    size_t n = 0;
    char *end;
    while (*text && n < cap) {
        out[n++] = strtof(text, &end);
        if (end == text) break;
        text = (*end == ',') ? end + 1 : end;
    }
    return n;
}

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc != 8) return 2;
    float z[1024], u[64], control[64];
    size_t dz = parse(argv[4], z, 1024), du = parse(argv[5], u, 64);
    size_t k = strtoul(argv[6], NULL, 10), calls = strtoul(argv[7], NULL, 10);
    OodOpenOptions options = ood_open_options_default();
    const char *dirs[] = {argv[3]};
    options.plugin_dirs = dirs;
    options.n_plugin_dirs = 1;
    OodFilter *f = NULL;
    char error[512];
    if (ood_filter_open(argv[1], argv[2], &options, &f, error, sizeof error) != OOD_STATUS_OK) {
        fprintf(stderr, "%s\n", error);
        return 1;
    }
    OodDecision d;
    for (size_t c = 0; c < calls + 100; c++) {
        OodCandidates cands = {OOD_CANDIDATE_KIND_UNIFORM, NULL, 0, 0, k, c};
        long long t0 = now_ns();
        OodStatus s = ood_filter(f, z, dz, u, du, &cands, 0.1, &d, control, du, NULL, 0);
        long long t1 = now_ns();
        if (s != OOD_STATUS_OK) {
            ood_filter_last_error(f, error, sizeof error);
            fprintf(stderr, "%s\n", error);
            return 1;
        }
        if (c >= 100) printf("%lld\n", t1 - t0);
    }
    ood_filter_free(f);
    return 0;
}
