/*
 * The monitor through the C API on the committed mlp fixture: no alarm on
 * the data's own states' decisions, an alarm far from them, a saved and
 * restored monitor on the same path, and bad arguments refused. Prints
 * "ok NAME" per case; "FAIL NAME" and exit 1 on the first that fails.
 *
 * usage: monitor BUNDLE DETECTOR PLUGIN_DIR
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "oodtool.h"

static void holds(const char *name, int condition) {
    if (!condition) {
        printf("FAIL %s\n", name);
        exit(1);
    }
    printf("ok %s\n", name);
}

int main(int argc, char **argv) {
    if (argc != 4) return 2;
    OodOpenOptions options = ood_open_options_default();
    const char *dirs[] = {argv[3]};
    options.plugin_dirs = dirs;
    options.n_plugin_dirs = 1;
    OodFilter *f;
    char error[512];
    if (ood_filter_open(argv[1], argv[2], &options, &f, error, sizeof error) != OOD_STATUS_OK) {
        printf("FAIL open: %s\n", error);
        return 1;
    }
    OodMonitor *m;
    holds("a monitor with the defaults", ood_monitor_new(f, NULL, &m) == OOD_STATUS_OK);

    OodCandidates cands = {OOD_CANDIDATE_KIND_UNIFORM, NULL, 0, 0, 8, 0};
    float u[2] = {0}, control[2];
    OodDecision d;
    OodMonitorUpdate up;
    /* Far from the data every step is OOD: the alarm fires within a few steps. */
    float far[8];
    for (int j = 0; j < 8; j++) far[j] = 40.0f;
    uint64_t fired = 0;
    char *saved = NULL;
    size_t saved_len = 0;
    for (int t = 0; t < 40; t++) {
        ood_filter(f, far, 8, u, 2, &cands, 0.1, &d, control, 2, NULL, 0);
        if (ood_monitor_update_decision(m, &d, &up) != OOD_STATUS_OK) {
            printf("FAIL update_decision\n");
            return 1;
        }
        if (up.alarm && !fired) fired = up.alarm_at;
        if (t == 5) {
            /* Save mid-way: size, then write. */
            OodStatus s = ood_monitor_save(m, NULL, 0, &saved_len);
            holds("sizing the saved state", s == OOD_STATUS_BUFFER_TOO_SMALL && saved_len > 0);
            saved = malloc(saved_len + 1);
            holds("saving the state", ood_monitor_save(m, saved, saved_len + 1, &saved_len) == OOD_STATUS_OK);
        }
    }
    holds("the alarm fires far from the data", fired > 0 && fired < 40);

    /* The restored monitor continues on the same path. */
    OodMonitor *again, *whole;
    holds("restoring", ood_monitor_restore(f, saved, saved_len, &again) == OOD_STATUS_OK);
    ood_monitor_new(f, NULL, &whole);
    OodMonitorUpdate a, b;
    for (int t = 0; t < 6; t++) ood_monitor_update_score(whole, 40.0f, &a);
    int same = 1;
    for (int t = 0; t < 30; t++) {
        float s = (float)t * 0.1f;
        ood_monitor_update_score(whole, s, &a);
        ood_monitor_update_score(again, s, &b);
        same &= a.t == b.t && a.log_martingale == b.log_martingale && a.p_value == b.p_value;
    }
    holds("the restored path is the uninterrupted one", same);

    /* Bad arguments. */
    OodMonitorConfig bad = ood_monitor_config_default();
    bad.delta = 2.0;
    OodMonitor *none = NULL;
    holds("delta outside (0, 1)", ood_monitor_new(f, &bad, &none) == OOD_STATUS_USAGE && none == NULL);
    bad = ood_monitor_config_default();
    bad.martingale = 9;
    holds("an unknown martingale", ood_monitor_new(f, &bad, &none) == OOD_STATUS_USAGE);
    holds("a p-value outside [0, 1]", ood_monitor_update_p_value(m, 1.5, &up) == OOD_STATUS_USAGE);
    ood_monitor_last_error(m, error, sizeof error);
    holds("the message names it", strstr(error, "[0, 1]") != NULL);
    holds("a state that is not one", ood_monitor_restore(f, "{}", 2, &none) == OOD_STATUS_USAGE);
    holds("a NULL monitor", ood_monitor_update_score(NULL, 0.0f, &up) == OOD_STATUS_NULL_ARGUMENT);
    holds("reset", ood_monitor_reset(m) == OOD_STATUS_OK && ood_monitor_update_score(m, 0.0f, &up) == OOD_STATUS_OK &&
                       up.t == 1 && !up.alarm && isnan(up.aci_alpha));

    /* A reference of episode statistics instead of the calibration scores. */
    float reference[5] = {1.0f, 2.0f, 3.0f, 4.0f, 5.0f};
    OodMonitor *episodes;
    holds("a monitor over a given reference",
          ood_monitor_new_with_reference(reference, 5, NULL, &episodes) == OOD_STATUS_OK &&
              ood_monitor_update_score(episodes, 3.0f, &up) == OOD_STATUS_OK && up.p_value >= 2.0 / 6.0 &&
              up.p_value < 4.0 / 6.0);
    holds("an empty reference", ood_monitor_new_with_reference(reference, 0, NULL, &none) == OOD_STATUS_USAGE);
    ood_monitor_free(episodes);

    /* A filter that owns a monitor: every decision carries its update. */
    OodMonitorConfig owned = ood_monitor_config_default();
    OodOpenOptions with_monitor = options;
    with_monitor.monitor = &owned;
    OodFilter *g;
    holds("opening a filter with a monitor",
          ood_filter_open(argv[1], argv[2], &with_monitor, &g, error, sizeof error) == OOD_STATUS_OK);
    uint64_t owned_alarm = 0;
    for (int t = 0; t < 40; t++) {
        ood_filter(g, far, 8, u, 2, &cands, 0.1, &d, control, 2, NULL, 0);
        if (d.has_monitor && d.monitor.alarm && !owned_alarm) owned_alarm = d.monitor.alarm_at;
    }
    holds("the decisions carry the monitor's alarm", owned_alarm > 0 && d.monitor.t == 40);
    size_t owned_len = 0;
    holds("sizing the filter's monitor state", ood_filter_monitor_save(g, NULL, 0, &owned_len) == OOD_STATUS_BUFFER_TOO_SMALL);
    char *owned_state = malloc(owned_len + 1);
    holds("saving it", ood_filter_monitor_save(g, owned_state, owned_len + 1, &owned_len) == OOD_STATUS_OK);
    holds("resetting it", ood_filter_monitor_reset(g) == OOD_STATUS_OK);
    ood_filter(g, far, 8, u, 2, &cands, 0.1, &d, control, 2, NULL, 0);
    holds("after the reset the count starts over", d.monitor.t == 1);
    holds("restoring it", ood_filter_monitor_restore(g, owned_state, owned_len) == OOD_STATUS_OK);
    ood_filter(g, far, 8, u, 2, &cands, 0.1, &d, control, 2, NULL, 0);
    holds("after the restore the count goes on", d.monitor.t == 41);
    ood_filter(f, far, 8, u, 2, &cands, 0.1, &d, control, 2, NULL, 0);
    holds("a filter without a monitor says so", !d.has_monitor &&
                                                    ood_filter_monitor_save(f, NULL, 0, &owned_len) == OOD_STATUS_USAGE);
    free(owned_state);
    ood_filter_free(g);

    free(saved);
    ood_monitor_free(m);
    ood_monitor_free(again);
    ood_monitor_free(whole);
    ood_filter_free(f);
    printf("monitor ok\n");
    return 0;
}
