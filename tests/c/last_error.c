/*
 * The thread-local last error (ood_last_error) on one shared filter: two
 * threads err differently at the same time, over and over (one passes a z
 * of the wrong length, the other an alpha that was not calibrated), and
 * each reads its own message, never the other's. The per-handle
 * ood_filter_last_error can show either thread's; it is only counted here.
 * Also: the status symbols match the header's enumerators, and a NULL
 * handle and a failed open set the thread's message.
 *
 * Prints "ok NAME" per check, "FAIL NAME: ..." with exit 1 on the first
 * that does not hold, and "last error is per thread" at the end.
 *
 * usage: last_error BUNDLE DETECTOR PLUGIN_DIR
 */
#define _POSIX_C_SOURCE 200809L

#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "oodtool.h"

#define ROUNDS 400

static OodFilter *f;
static pthread_barrier_t barrier;

static void holds(const char *name, int condition, const char *detail) {
    if (!condition) {
        printf("FAIL %s: %s\n", name, detail ? detail : "");
        exit(1);
    }
    printf("ok %s\n", name);
}

struct worker {
    const char *name;
    /* 1: a z of the wrong length; 2: an uncalibrated alpha. */
    int fault;
    OodStatus want;
    const char *mine;
    const char *theirs;
    int wrong;
    int handle_showed_theirs;
    char failure[1200];
};

static void *work(void *arg) {
    struct worker *w = arg;
    float z[8] = {0}, u[2] = {0}, control[2];
    OodDecision d;
    OodCandidates uniform = {OOD_CANDIDATE_KIND_UNIFORM, NULL, 0, 0, 4, 1};
    char message[1024], handle[1024];
    for (int i = 0; i < ROUNDS; i++) {
        /* Both threads call at the same moment. */
        pthread_barrier_wait(&barrier);
        OodStatus s = w->fault == 1
                          ? ood_filter(f, z, 3, u, 2, &uniform, 0.1, &d, control, 2, NULL, 0)
                          : ood_filter(f, z, 8, u, 2, &uniform, 0.3, &d, control, 2, NULL, 0);
        /* Both have failed before either reads. */
        pthread_barrier_wait(&barrier);
        size_t n = ood_last_error(message, sizeof message);
        ood_filter_last_error(f, handle, sizeof handle);
        if (!w->wrong && (s != w->want || n != strlen(message) || !strstr(message, w->mine) ||
                          strstr(message, w->theirs))) {
            w->wrong = 1;
            snprintf(w->failure, sizeof w->failure, "round %d: status %s, message: %s", i,
                     ood_status_symbol(s), message);
        }
        if (strstr(handle, w->theirs)) {
            w->handle_showed_theirs++;
        }
    }
    /* Every round runs, so that both threads meet at every barrier. */
    return NULL;
}

int main(int argc, char **argv) {
    if (argc != 4) {
        fprintf(stderr, "usage: %s BUNDLE DETECTOR PLUGIN_DIR\n", argv[0]);
        return 2;
    }
    char message[1024];

    holds("symbol of OK", strcmp(ood_status_symbol(OOD_STATUS_OK), "OOD_STATUS_OK") == 0, NULL);
    holds("symbol of USAGE", strcmp(ood_status_symbol(OOD_STATUS_USAGE), "OOD_STATUS_USAGE") == 0, NULL);
    holds("symbol of ALPHA_NOT_CALIBRATED",
          strcmp(ood_status_symbol(OOD_STATUS_ALPHA_NOT_CALIBRATED), "OOD_STATUS_ALPHA_NOT_CALIBRATED") == 0,
          NULL);
    holds("symbol of PANIC", strcmp(ood_status_symbol(OOD_STATUS_PANIC), "OOD_STATUS_PANIC") == 0, NULL);
    holds("symbol of no status", strcmp(ood_status_symbol(42), "unknown status") == 0, NULL);
    holds("name of USAGE", strcmp(ood_status_name(OOD_STATUS_USAGE), "bad usage or input") == 0, NULL);

    holds("no failure yet", ood_last_error(message, sizeof message) == 0 && message[0] == '\0', message);
    OodFilter *none = NULL;
    OodStatus s = ood_filter_open("/no/such/bundle", argv[2], NULL, &none, NULL, 0);
    ood_last_error(message, sizeof message);
    holds("a failed open sets it", s != OOD_STATUS_OK && strstr(message, "/no/such/bundle"), message);
    size_t dz, du;
    s = ood_filter_dims(NULL, &dz, &du);
    ood_last_error(message, sizeof message);
    holds("a NULL handle sets it", s == OOD_STATUS_NULL_ARGUMENT && strstr(message, "NULL"), message);
    size_t full = ood_last_error(NULL, 0);
    char small[5];
    size_t again = ood_last_error(small, sizeof small);
    holds("a short buffer gets a truncated copy and the full length",
          full == again && full == strlen(message) && strlen(small) == 4 && strncmp(small, message, 4) == 0,
          small);

    OodOpenOptions options = ood_open_options_default();
    const char *dirs[] = {argv[3]};
    options.plugin_dirs = dirs;
    options.n_plugin_dirs = 1;
    if (ood_filter_open(argv[1], argv[2], &options, &f, message, sizeof message) != OOD_STATUS_OK) {
        printf("FAIL open: %s\n", message);
        return 1;
    }
    holds("a success leaves it", ood_last_error(NULL, 0) == full, NULL);

    struct worker wrong_z = {"wrong z length", 1, OOD_STATUS_USAGE, "z holds 3 values", "not calibrated",
                             0, 0, {0}};
    struct worker uncalibrated = {"uncalibrated alpha", 2, OOD_STATUS_ALPHA_NOT_CALIBRATED,
                                  "alpha 0.3 is not calibrated", "z holds", 0, 0, {0}};
    pthread_barrier_init(&barrier, NULL, 2);
    pthread_t a, b;
    pthread_create(&a, NULL, work, &wrong_z);
    pthread_create(&b, NULL, work, &uncalibrated);
    pthread_join(a, NULL);
    pthread_join(b, NULL);
    pthread_barrier_destroy(&barrier);
    holds("the wrong-z thread reads its own message every round", !wrong_z.wrong, wrong_z.failure);
    holds("the uncalibrated thread reads its own message every round", !uncalibrated.wrong,
          uncalibrated.failure);
    printf("ok the per-handle message showed the other thread's %d and %d times of %d\n",
           wrong_z.handle_showed_theirs, uncalibrated.handle_showed_theirs, ROUNDS);

    ood_last_error(message, sizeof message);
    holds("the main thread's own message is untouched by the workers", strstr(message, "NULL") != NULL,
          message);
    ood_filter_free(f);
    printf("last error is per thread\n");
    return 0;
}
