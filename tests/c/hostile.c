/*
 * Hostile and mistaken inputs through the C API, on the committed mlp
 * fixture (Dz = 8, Du = 2, bounds [-1, 1], obs [6]): each must come back as
 * a status and a message naming the argument, or as the documented
 * decision; none may abort the process. Prints "ok NAME" per case, and
 * "FAIL NAME: ..." with exit 1 on the first that does not hold.
 *
 * usage: hostile BUNDLE DETECTOR PLUGIN_DIR
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "oodtool.h"

static OodFilter *f;
static char message[1024];

static void expect(const char *name, OodStatus got, OodStatus want, const char *needle) {
    ood_filter_last_error(f, message, sizeof message);
    if (got != want || (needle && !strstr(message, needle))) {
        printf("FAIL %s: status %d (wanted %d), message: %s\n", name, (int)got, (int)want, message);
        exit(1);
    }
    printf("ok %s\n", name);
}

static void holds(const char *name, int condition) {
    if (!condition) {
        printf("FAIL %s\n", name);
        exit(1);
    }
    printf("ok %s\n", name);
}

int main(int argc, char **argv) {
    if (argc != 4) {
        fprintf(stderr, "usage: %s BUNDLE DETECTOR PLUGIN_DIR\n", argv[0]);
        return 2;
    }
    OodOpenOptions options = ood_open_options_default();
    const char *dirs[] = {argv[3]};
    options.plugin_dirs = dirs;
    options.n_plugin_dirs = 1;
    char error[1024];

    /* Thread counts past the cap are refused before any thread starts. */
    options.onnx_threads = 100000;
    OodStatus s = ood_filter_open(argv[1], argv[2], &options, &f, error, sizeof error);
    holds("onnx_threads past the cap", s == OOD_STATUS_USAGE && strstr(error, "at most 256"));
    options.onnx_threads = 1;
    options.surrogate_threads = 100000;
    s = ood_filter_open(argv[1], argv[2], &options, &f, error, sizeof error);
    holds("surrogate_threads past the cap", s == OOD_STATUS_USAGE && strstr(error, "at most 256"));
    options.surrogate_threads = 1;
    if (ood_filter_open(argv[1], argv[2], &options, &f, error, sizeof error) != OOD_STATUS_OK) {
        printf("FAIL open: %s\n", error);
        return 1;
    }

    float z[8] = {0}, u[2] = {0}, control[2], scores[16];
    OodDecision d;
    size_t k;
    OodCandidates uniform = {OOD_CANDIDATE_KIND_UNIFORM, NULL, 0, 0, 16, 1};

    /* A [4, 1] set on a Du = 2 bundle is not 2 controls. */
    float set[4] = {0.1f, 0.2f, 0.3f, 0.4f};
    OodCandidates explicit_set = {OOD_CANDIDATE_KIND_EXPLICIT, set, 4, 1, 0, 0};
    expect("explicit set of the wrong width",
           ood_filter(f, z, 8, u, 2, &explicit_set, 0.1, &d, control, 2, NULL, 0), OOD_STATUS_USAGE,
           "control_dim is 1");
    expect("candidate count of the wrong width", ood_filter_candidate_count(f, &explicit_set, &k),
           OOD_STATUS_USAGE, "Du = 2");

    /* A billion uniform candidates: refused, never allocated. */
    OodCandidates huge = {OOD_CANDIDATE_KIND_UNIFORM, NULL, 0, 0, 1000000000, 0};
    expect("candidate count past the cap", ood_filter_candidate_count(f, &huge, &k), OOD_STATUS_USAGE,
           "at most 65536");
    expect("filter past the cap", ood_filter(f, z, 8, u, 2, &huge, 0.1, &d, control, 2, NULL, 0),
           OOD_STATUS_USAGE, "at most 65536");
    OodCandidates at_cap = {OOD_CANDIDATE_KIND_UNIFORM, NULL, 0, 0, 65536, 0};
    expect("candidate count at the cap", ood_filter_candidate_count(f, &at_cap, &k), OOD_STATUS_OK, NULL);
    holds("the count at the cap", k == 65536);
    float zs[64 * 8] = {0}, us[64 * 2] = {0}, controls[64 * 2];
    OodDecision ds[64];
    expect("a batch past the transitions cap",
           ood_filter_batch(f, zs, us, 64, &at_cap, 0.1, ds, controls), OOD_STATUS_USAGE, "split the batch");
    expect("a batch whose size overflows",
           ood_filter_batch(f, zs, us, SIZE_MAX, &uniform, 0.1, ds, controls), OOD_STATUS_USAGE, "too large");
    OodCandidates bad_kind = {7, NULL, 0, 0, 4, 0};
    expect("an unknown candidate kind", ood_filter(f, z, 8, u, 2, &bad_kind, 0.1, &d, control, 2, NULL, 0),
           OOD_STATUS_USAGE, "OodCandidateKind");

    /* A grid over the bounds: k^Du controls, both bounds included; past
       the cap refused. */
    OodCandidates grid = {OOD_CANDIDATE_KIND_GRID, NULL, 0, 0, 3, 0};
    expect("a 3-point grid", ood_filter_candidate_count(f, &grid, &k), OOD_STATUS_OK, NULL);
    holds("a 3-point grid on Du = 2 holds 9 controls", k == 9);
    float grid_controls[9 * 2];
    expect("scoring the grid", ood_score_controls(f, z, 8, &grid, 0.1, scores, NULL, NULL, grid_controls, 9, &k),
           OOD_STATUS_OK, NULL);
    holds("the grid's corners are the bounds", grid_controls[0] == -1.0f && grid_controls[1] == -1.0f &&
                                                   grid_controls[16] == 1.0f && grid_controls[17] == 1.0f);
    OodCandidates big_grid = {OOD_CANDIDATE_KIND_GRID, NULL, 0, 0, 1000, 0};
    expect("a grid past the cap", ood_filter_candidate_count(f, &big_grid, &k), OOD_STATUS_USAGE, "65536");

    /* Lengths that do not fit the bundle. */
    expect("z of the wrong length", ood_filter(f, z, 5, u, 2, &uniform, 0.1, &d, control, 2, NULL, 0),
           OOD_STATUS_USAGE, "z holds 5 values");
    expect("u_ref of the wrong length", ood_filter(f, z, 8, u, 1, &uniform, 0.1, &d, control, 2, NULL, 0),
           OOD_STATUS_USAGE, "u_ref holds 1 values");
    expect("a control buffer too short", ood_filter(f, z, 8, u, 2, &uniform, 0.1, &d, control, 1, NULL, 0),
           OOD_STATUS_BUFFER_TOO_SMALL, NULL);
    expect("a NULL filter", ood_filter(NULL, z, 8, u, 2, &uniform, 0.1, &d, control, 2, NULL, 0),
           OOD_STATUS_NULL_ARGUMENT, NULL);

    /* A control outside the bounds is OOD by default, whatever it scores. */
    float outside[2] = {5.0f, 0.0f};
    expect("an out-of-bounds reference", ood_filter(f, z, 8, outside, 2, &uniform, 0.1, &d, control, 2, scores, 16),
           OOD_STATUS_OK, NULL);
    holds("the out-of-bounds reference is rejected", d.reference_rejected && d.chosen >= 0 && d.n_warnings > 0);
    float strict_score = d.reference_score;
    OodFilter *lenient;
    options.score_out_of_bounds = true;
    if (ood_filter_open(argv[1], argv[2], &options, &lenient, error, sizeof error) != OOD_STATUS_OK) {
        printf("FAIL open lenient: %s\n", error);
        return 1;
    }
    OodDecision e;
    s = ood_filter(lenient, z, 8, outside, 2, &uniform, 0.1, &e, control, 2, NULL, 0);
    holds("scored when asked", s == OOD_STATUS_OK && e.reference_score == strict_score &&
                                   e.reference_rejected == (e.reference_score > e.tau));
    ood_filter_free(lenient);

    /* A NaN control fails closed. */
    float nan_u[2] = {NAN, 0.0f};
    expect("a NaN reference", ood_filter(f, z, 8, nan_u, 2, &uniform, 0.1, &d, control, 2, NULL, 0),
           OOD_STATUS_OK, NULL);
    holds("the NaN reference is rejected", d.reference_rejected && isinf(d.reference_score));

    /* C's 0.1f is the level calibrated at 0.1. */
    float tau, tau_f;
    ood_filter_threshold(f, 0.1, &tau);
    expect("a float alpha", ood_filter_threshold(f, 0.1f, &tau_f), OOD_STATUS_OK, NULL);
    holds("the float alpha's threshold", tau == tau_f);
    expect("an uncalibrated alpha", ood_filter_threshold(f, 0.1001, &tau_f), OOD_STATUS_ALPHA_NOT_CALIBRATED,
           "not calibrated");

    /* The fallback rule: the reference rejected and every candidate OOD. */
    float far[8];
    for (int j = 0; j < 8; j++) far[j] = 400.0f;
    ood_filter(f, far, 8, u, 2, &uniform, 0.1, &d, control, 2, NULL, 0);
    holds("far from the data the planner falls back", d.reference_rejected && d.all_ood && d.needs_fallback);

    /* The lookahead filter: horizon 1 is the one-step filter; bad
       horizons and rollouts are refused. */
    OodDecision one, ahead;
    float scores_one[16], scores_ahead[16];
    ood_filter(f, z, 8, u, 2, &uniform, 0.1, &one, control, 2, scores_one, 16);
    expect("filter_ahead at horizon 1",
           ood_filter_ahead(f, z, 8, u, 2, &uniform, 0.1, 1, OOD_ROLLOUT_HELD, &ahead, control, 2, scores_ahead, 16),
           OOD_STATUS_OK, NULL);
    holds("horizon 1 decides as the one-step filter",
          ahead.chosen == one.chosen && ahead.best_candidate == one.best_candidate);
    expect("horizon 0", ood_filter_ahead(f, z, 8, u, 2, &uniform, 0.1, 0, OOD_ROLLOUT_HELD, &ahead, control, 2, NULL, 0),
           OOD_STATUS_USAGE, "1..=64");
    expect("horizon 65", ood_filter_ahead(f, z, 8, u, 2, &uniform, 0.1, 65, OOD_ROLLOUT_HELD, &ahead, control, 2, NULL, 0),
           OOD_STATUS_USAGE, "1..=64");
    expect("an unknown rollout", ood_filter_ahead(f, z, 8, u, 2, &uniform, 0.1, 3, 7, &ahead, control, 2, NULL, 0),
           OOD_STATUS_USAGE, "OodRollout");
    expect("a least-OOD rollout", ood_filter_ahead(f, z, 8, u, 2, &uniform, 0.1, 3, OOD_ROLLOUT_LEAST_OOD, &ahead, control, 2,
                                                  scores_ahead, 16),
           OOD_STATUS_OK, NULL);

    /* Observations must have the declared shape. */
    OodObserver *o;
    ood_observer_new(f, &o);
    float obs[6] = {0}, latent[8];
    size_t wrong[2] = {2, 3}, right[1] = {6};
    OodObservation step = {OOD_DTYPE_FLOAT32, obs, 6, wrong, 2};
    s = ood_observer_observe(o, &step, 1, u, 2, latent, 8);
    ood_observer_last_error(o, message, sizeof message);
    holds("an observation of another shape", s == OOD_STATUS_USAGE && strstr(message, "declares [6]"));
    step.ndim = 100000;
    s = ood_observer_observe(o, &step, 1, u, 2, latent, 8);
    holds("an absurd ndim", s == OOD_STATUS_USAGE);
    step.shape = NULL;
    step.ndim = 1;
    s = ood_observer_observe(o, &step, 1, u, 2, latent, 8);
    holds("a NULL shape", s == OOD_STATUS_NULL_ARGUMENT);
    step.shape = right;
    s = ood_observer_observe(o, &step, 1, u, 2, latent, 8);
    holds("the declared shape", s == OOD_STATUS_OK);
    ood_observer_free(o);

    ood_filter_free(f);
    printf("all hostile inputs handled\n");
    return 0;
}
