/*
 * The safety filter from C: open a bundle and a calibrated detector, score
 * candidate controls, filter a reference control, and encode an
 * observation. Prints one line per result for the test that compares them
 * with the Rust API.
 *
 * usage: filter_c BUNDLE DETECTOR PLUGIN_DIR Z U_REF OBS
 * (PLUGIN_DIR empty: the plugins installed beside the library)
 * (Z, U_REF and OBS as comma-separated numbers)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "oodtool.h"

static size_t parse(const char *text, float *out, size_t cap) {
    size_t n = 0;
    char *end;
    while (*text && n < cap) {
        out[n++] = strtof(text, &end);
        text = (*end == ',') ? end + 1 : end;
        if (end == text && *end != ',') break;
    }
    return n;
}

static int fail(OodFilter *f, const char *what) {
    char message[512];
    ood_filter_last_error(f, message, sizeof message);
    fprintf(stderr, "%s: %s\n", what, message);
    return 1;
}

int main(int argc, char **argv) {
    if (argc != 7) {
        fprintf(stderr, "usage: %s BUNDLE DETECTOR PLUGIN_DIR Z U_REF OBS\n", argv[0]);
        return 2;
    }
    float z[256], u_ref[16], obs[1024];
    size_t dz_given = parse(argv[4], z, 256);
    size_t du_given = parse(argv[5], u_ref, 16);
    size_t obs_len = parse(argv[6], obs, 1024);

    OodOpenOptions options = ood_open_options_default();
    const char *dirs[] = {argv[3]};
    /* An empty PLUGIN_DIR: the plugins installed beside the library, then
       the search order. */
    options.plugin_dirs = dirs;
    options.n_plugin_dirs = argv[3][0] ? 1 : 0;
    OodFilter *f = NULL;
    char error[512];
    if (ood_filter_open(argv[1], argv[2], &options, &f, error, sizeof error) != OOD_STATUS_OK) {
        fprintf(stderr, "open: %s\n", error);
        return 1;
    }
    printf("version %s\n", ood_version());
    size_t dz, du;
    ood_filter_dims(f, &dz, &du);
    if (dz != dz_given || du != du_given) {
        fprintf(stderr, "z has %zu values and u_ref %zu; the filter has Dz = %zu, Du = %zu\n",
                dz_given, du_given, dz, du);
        return 2;
    }
    printf("dims %zu %zu\n", dz, du);
    float tau;
    if (ood_filter_threshold(f, 0.1, &tau) != OOD_STATUS_OK) return fail(f, "threshold");
    printf("tau %.9g\n", tau);

    OodCandidates cands = {OOD_CANDIDATE_KIND_UNIFORM, NULL, 0, 0, 16, 7};
    float scores[16], controls[16 * 16];
    double p[16];
    uint8_t ood[16];
    size_t k;
    if (ood_score_controls(f, z, dz, &cands, 0.1, scores, p, ood, controls, 16, &k) != OOD_STATUS_OK)
        return fail(f, "score_controls");
    for (size_t i = 0; i < k; i++)
        printf("score %zu %.9g %.9g %d\n", i, scores[i], p[i], ood[i]);

    OodDecision d;
    float control[16];
    if (ood_filter(f, z, dz, u_ref, du, &cands, 0.1, &d, control, du, scores, 16) != OOD_STATUS_OK)
        return fail(f, "filter");
    printf("decision %lld %d %.9g %zu %.9g %d", (long long)d.chosen, d.reference_rejected,
           d.reference_score, d.best_candidate, d.best_score, d.all_ood);
    for (size_t j = 0; j < du; j++) printf(" %.9g", control[j]);
    printf("\n");

    /* Two states: z, and z moved far from the data. */
    float zs[512], us[32], batch_controls[32];
    OodDecision ds[2];
    for (size_t j = 0; j < dz; j++) {
        zs[j] = z[j];
        zs[dz + j] = z[j] + 40.0f;
    }
    for (size_t j = 0; j < du; j++) us[j] = us[du + j] = u_ref[j];
    if (ood_filter_batch(f, zs, us, 2, &cands, 0.1, ds, batch_controls) != OOD_STATUS_OK)
        return fail(f, "filter_batch");
    for (int i = 0; i < 2; i++) {
        printf("batch %d %lld %zu %.9g %d", i, (long long)ds[i].chosen, ds[i].best_candidate,
               ds[i].best_score, ds[i].all_ood);
        for (size_t j = 0; j < du; j++) printf(" %.9g", batch_controls[i * du + j]);
        printf("\n");
    }

    bool avoid;
    size_t best;
    float best_score;
    if (ood_in_avoid_set(f, zs + dz, dz, &cands, 0.1, &avoid, &best, &best_score) != OOD_STATUS_OK)
        return fail(f, "in_avoid_set");
    printf("avoid %d %zu %.9g\n", avoid, best, best_score);

    OodObserver *o = NULL;
    if (ood_observer_new(f, &o) != OOD_STATUS_OK) return fail(f, "observer");
    const size_t obs_shape[1] = {obs_len};
    OodObservation step = {OOD_DTYPE_FLOAT32, obs, obs_len, obs_shape, 1};
    float latent[256], zero_u[16] = {0};
    if (ood_observer_observe(o, &step, 1, zero_u, du, latent, 256) != OOD_STATUS_OK) {
        ood_observer_last_error(o, error, sizeof error);
        fprintf(stderr, "observe: %s\n", error);
        return 1;
    }
    printf("observe");
    for (size_t j = 0; j < dz; j++) printf(" %.9g", latent[j]);
    printf("\n");
    ood_observer_free(o);

    /* An alpha the detector was not calibrated at is an error with a message. */
    OodStatus s = ood_filter_threshold(f, 0.37, &tau);
    ood_filter_last_error(f, error, sizeof error);
    printf("uncalibrated %d %s\n", (int)s, strstr(error, "not calibrated") ? "named" : error);

    ood_filter_free(f);
    return 0;
}
