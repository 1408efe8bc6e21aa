// The safety filter from C++: the same steps as filter.c, with the handles
// held by std::unique_ptr so that every path frees them.
//
// usage: filter_cpp BUNDLE DETECTOR PLUGIN_DIR Z U_REF OBS
#include <cstdio>
#include <cstring>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "oodtool.h"

namespace {

struct FilterFree {
    void operator()(OodFilter *f) const { ood_filter_free(f); }
};
struct ObserverFree {
    void operator()(OodObserver *o) const { ood_observer_free(o); }
};
using Filter = std::unique_ptr<OodFilter, FilterFree>;
using Observer = std::unique_ptr<OodObserver, ObserverFree>;

std::vector<float> parse(const std::string &text) {
    std::vector<float> out;
    std::stringstream in(text);
    std::string item;
    while (std::getline(in, item, ',')) out.push_back(std::stof(item));
    return out;
}

void check(OodStatus s, const Filter &f, const char *what) {
    if (s != OOD_STATUS_OK) {
        char message[512];
        ood_filter_last_error(f.get(), message, sizeof message);
        throw std::runtime_error(std::string(what) + ": " + message);
    }
}

int run(char **argv) {
    std::vector<float> z = parse(argv[4]), u_ref = parse(argv[5]), obs = parse(argv[6]);
    OodOpenOptions options = ood_open_options_default();
    const char *dirs[] = {argv[3]};
    options.plugin_dirs = dirs;
    options.n_plugin_dirs = argv[3][0] ? 1 : 0;  // empty: the installed plugins
    OodFilter *raw = nullptr;
    char error[512];
    if (ood_filter_open(argv[1], argv[2], &options, &raw, error, sizeof error) != OOD_STATUS_OK)
        throw std::runtime_error(std::string("open: ") + error);
    Filter f(raw);
    std::printf("version %s\n", ood_version());
    size_t dz, du;
    check(ood_filter_dims(f.get(), &dz, &du), f, "dims");
    if (z.size() != dz || u_ref.size() != du) throw std::runtime_error("z or u_ref has the wrong size");
    std::printf("dims %zu %zu\n", dz, du);
    float tau;
    check(ood_filter_threshold(f.get(), 0.1, &tau), f, "threshold");
    std::printf("tau %.9g\n", tau);

    const OodCandidates cands = {OOD_CANDIDATE_KIND_UNIFORM, nullptr, 0, 0, 16, 7};
    size_t k;
    check(ood_filter_candidate_count(f.get(), &cands, &k), f, "candidate_count");
    std::vector<float> scores(k), controls(k * du);
    std::vector<double> p(k);
    std::vector<uint8_t> ood(k);
    check(ood_score_controls(f.get(), z.data(), dz, &cands, 0.1, scores.data(), p.data(), ood.data(),
                             controls.data(), k, &k),
          f, "score_controls");
    for (size_t i = 0; i < k; i++) std::printf("score %zu %.9g %.9g %d\n", i, scores[i], p[i], ood[i]);

    OodDecision d;
    std::vector<float> control(du);
    check(ood_filter(f.get(), z.data(), dz, u_ref.data(), du, &cands, 0.1, &d, control.data(), du,
                     scores.data(), k),
          f, "filter");
    std::printf("decision %lld %d %.9g %zu %.9g %d", static_cast<long long>(d.chosen), d.reference_rejected,
                d.reference_score, d.best_candidate, d.best_score, d.all_ood);
    for (float c : control) std::printf(" %.9g", c);
    std::printf("\n");

    std::vector<float> zs(z), us(u_ref);
    for (float v : z) zs.push_back(v + 40.0f);
    us.insert(us.end(), u_ref.begin(), u_ref.end());
    OodDecision ds[2];
    std::vector<float> batch_controls(2 * du);
    check(ood_filter_batch(f.get(), zs.data(), us.data(), 2, &cands, 0.1, ds, batch_controls.data()), f,
          "filter_batch");
    for (int i = 0; i < 2; i++) {
        std::printf("batch %d %lld %zu %.9g %d", i, static_cast<long long>(ds[i].chosen), ds[i].best_candidate,
                    ds[i].best_score, ds[i].all_ood);
        for (size_t j = 0; j < du; j++) std::printf(" %.9g", batch_controls[i * du + j]);
        std::printf("\n");
    }

    bool avoid;
    size_t best;
    float best_score;
    check(ood_in_avoid_set(f.get(), zs.data() + dz, dz, &cands, 0.1, &avoid, &best, &best_score), f,
          "in_avoid_set");
    std::printf("avoid %d %zu %.9g\n", avoid, best, best_score);

    OodObserver *raw_o = nullptr;
    check(ood_observer_new(f.get(), &raw_o), f, "observer");
    Observer o(raw_o);
    const size_t obs_shape[1] = {obs.size()};
    const OodObservation step = {OOD_DTYPE_FLOAT32, obs.data(), obs.size(), obs_shape, 1};
    std::vector<float> latent(dz), zero_u(du, 0.0f);
    if (ood_observer_observe(o.get(), &step, 1, zero_u.data(), du, latent.data(), dz) != OOD_STATUS_OK) {
        ood_observer_last_error(o.get(), error, sizeof error);
        throw std::runtime_error(std::string("observe: ") + error);
    }
    std::printf("observe");
    for (float v : latent) std::printf(" %.9g", v);
    std::printf("\n");

    OodStatus s = ood_filter_threshold(f.get(), 0.37, &tau);
    ood_filter_last_error(f.get(), error, sizeof error);
    std::printf("uncalibrated %d %s\n", static_cast<int>(s), std::strstr(error, "not calibrated") ? "named" : error);
    return 0;
}

}  // namespace

int main(int argc, char **argv) {
    if (argc != 7) {
        std::fprintf(stderr, "usage: %s BUNDLE DETECTOR PLUGIN_DIR Z U_REF OBS\n", argv[0]);
        return 2;
    }
    try {
        return run(argv);
    } catch (const std::exception &e) {
        std::fprintf(stderr, "%s\n", e.what());
        return 1;
    }
}
