# The two commands of the README:
#   make demo   the main job on the Dubins car: data, encode, fit and calibrate
#               a flow-matching detector, and filter a random policy closed loop
#   make test   runs the whole test suite
# Both install what they need first (Debian packages for FAISS and OpenBLAS).

CARGO ?= cargo
APT_PACKAGES := cmake g++ make pkg-config libopenblas-dev liblapack-dev python3-venv python3-pip
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
DEMO := target/demo
OODTOOL := target/debug/oodtool
# ONNX Runtime comes from the onnxruntime wheel on PyPI: the shared library
# is unpacked from onnxruntime/capi/ into deps/onnxruntime/.
ORT_VERSION := 1.31.1
ORT_LIB := deps/onnxruntime/libonnxruntime.so

.PHONY: deps build fixtures fixtures-models demo quickstart test lint bench install-capi python-wheel python-package relocated

deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  $(SUDO) apt-get update && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y --no-install-recommends $$missing; \
	fi
	@command -v $(CARGO) >/dev/null || { echo "cargo not found: install Rust with rustup (https://rustup.rs)"; exit 1; }
	@$(MAKE) --no-print-directory $(ORT_LIB)

$(ORT_LIB):
	@command -v python3 >/dev/null || { echo "python3 with pip is needed to fetch the onnxruntime wheel"; exit 1; }
	rm -rf deps/wheels && mkdir -p deps/wheels deps/onnxruntime
	python3 -m pip download --quiet --no-deps --only-binary=:all: --implementation cp --python-version 3.11 \
	  --platform manylinux_2_28_x86_64 onnxruntime==$(ORT_VERSION) -d deps/wheels
	python3 -c "import glob, zipfile; z = zipfile.ZipFile(glob.glob('deps/wheels/onnxruntime-*.whl')[0]); \
	  open('$(ORT_LIB).tmp', 'wb').write(z.read('onnxruntime/capi/libonnxruntime.so.$(ORT_VERSION)'))"
	mv $(ORT_LIB).tmp $(ORT_LIB)
	rm -rf deps/wheels

# The Python environment for models/ (JAX, jax2onnx, onnxruntime); only
# needed to rebuild the fixtures or run the Python reference benchmarks.
PYENV := deps/pyenv
$(PYENV)/bin/python: models/requirements.txt
	python3 -m venv $(PYENV)
	$(PYENV)/bin/pip install --quiet -r models/requirements.txt
	touch $@

fixtures-models: $(PYENV)/bin/python
	$(PYENV)/bin/python models/make_fixtures.py

# FAISS compiles from source on the first build (about 5 minutes on 2 cores).
build: deps
	$(CARGO) build --workspace --locked

fixtures: deps
	$(CARGO) build --locked --manifest-path tests/fixtures/Cargo.toml --target-dir target/fixtures
	$(CARGO) build --locked --manifest-path tests/fixtures/skewed/Cargo.toml --target-dir target/fixtures
	$(CARGO) build --locked --manifest-path tests/fixtures/abort/Cargo.toml --target-dir target/fixtures
	$(CARGO) build --locked --manifest-path tests/fixtures/without-layout/Cargo.toml --target-dir target/fixtures

# The main job, from committed bundles: Dubins demonstrations, encoded by the
# sensitivity-regularized lam10_zu4 model, a flow-matching detector fitted
# and calibrated by the CLI, then the random reference policy closed loop,
# unfiltered against filtered, over the same 200 trial seeds.
DUBINS := target/debug/dubins
LAM := models/dubins/lam10_zu4
demo: build
	rm -rf $(DEMO) && mkdir -p $(DEMO)
	@echo "== 1/5 Dubins demonstrations: 300 episodes, seed 0"
	$(DUBINS) generate --out $(DEMO)/data --seed 0 --episodes 300
	@echo "== 2/5 encoding them with $(LAM)"
	$(OODTOOL) encode --model $(LAM) --obs $(DEMO)/data/train.npz --out $(DEMO)/train.npz
	$(OODTOOL) encode --model $(LAM) --obs $(DEMO)/data/cal.npz --out $(DEMO)/cal.npz
	@echo "== 3/5 fitting a flow-matching detector on the train split"
	$(OODTOOL) fit --surrogate fm --train $(DEMO)/train.npz --out $(DEMO)/fm
	@echo "== 4/5 calibrating it at alpha 0.1 on the held-out episodes"
	$(OODTOOL) calibrate --detector $(DEMO)/fm --data $(DEMO)/cal.npz --alpha 0.1
	@echo "== 5/5 closed loop: the random policy unfiltered, filtered (K = 16), and the oracle"
	target/debug/planner table --models $(LAM) --detector $(DEMO)/fm --trials 200
	@echo "demo files are in $(DEMO)/"

# The synthetic quick start: the CLI end to end on generated latents.
quickstart: build
	rm -rf $(DEMO)-quick && mkdir -p $(DEMO)-quick
	cd $(DEMO)-quick && ../../$(OODTOOL) synth --out-prefix all --episodes 200 --steps 50 --dz 8
	cd $(DEMO)-quick && ../../$(OODTOOL) split --data all.npz --by episode --fractions 0.7,0.15,0.15 --seed 0 --out-prefix d
	cd $(DEMO)-quick && ../../$(OODTOOL) plugins
	cd $(DEMO)-quick && ../../$(OODTOOL) fit --surrogate knn --train d_train.npz --out det --config k=20
	cd $(DEMO)-quick && ../../$(OODTOOL) calibrate --detector det --data d_cal.npz --alpha 0.1 --alpha 0.05
	cd $(DEMO)-quick && ../../$(OODTOOL) score --detector det --data d_test.npz --out scores.csv
	cd $(DEMO)-quick && ../../$(OODTOOL) eval --detector det --id d_test.npz --ood all_ood.npz
	cd $(DEMO)-quick && ../../$(OODTOOL) inspect det
	@echo "quick-start files are in $(DEMO)-quick/"

test: build fixtures $(PYENV)/bin/python
	$(CARGO) test --workspace --locked
	$(PYENV)/bin/python -m pytest -q models/tests
	@$(MAKE) --no-print-directory python-package
	@$(MAKE) --no-print-directory relocated

# The Python package as host/python/README.md installs it: one wheel
# (maturin builds the extension in release: 1.5 to 4 minutes the first
# time, a few seconds after), carrying the built-in plugins of the
# PLUGIN_PROFILE build inside the package, installed into a fresh venv, then
# its tests and the example planner.
PYPKG := target/pyvenv
PYPLUGINS := host/python/python/oodtool/plugins
PLUGIN_PROFILE ?= debug
PLUGINS := knn fm ensemble
WHEELS := target/wheels
python-wheel: build
	rm -rf $(PYPLUGINS) $(WHEELS) && mkdir -p $(PYPLUGINS)
	for p in $(PLUGINS); do install -m 755 target/$(PLUGIN_PROFILE)/liboodtool_$$p.so $(PYPLUGINS)/; done
	@test -x $(PYPKG)/bin/pip || python3 -m venv $(PYPKG)
	@echo "building the oodtool wheel (the extension in release: 1.5 to 4 minutes the first time)"
	@start=$$(date +%s); $(PYPKG)/bin/pip wheel --quiet --no-deps ./host/python -w $(WHEELS) && \
	  echo "wheel built in $$(( $$(date +%s) - start )) s: $$(ls $(WHEELS))"

python-package: python-wheel
	rm -rf $(PYPKG) && python3 -m venv $(PYPKG)
	$(PYPKG)/bin/pip install --quiet "$$(ls $(WHEELS)/oodtool-*.whl)[test]"
	$(PYPKG)/bin/python -m pytest -q host/python/tests

# The wheel and the C library installed outside the source tree, then run
# with the tree's target/ and deps/ hidden (host/python/tests/relocated.sh).
relocated: python-wheel
	sh host/python/tests/relocated.sh $(WHEELS) $(PLUGIN_PROFILE)

lint: deps
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings

# The C library, its header and pkg-config file under PREFIX, and the
# built-in plugins and ONNX Runtime in PREFIX/lib/oodtool/, where the library
# finds them relative to itself (host/capi/README.md). It builds the package
# set `make bench` builds, so that one release build serves both; the first
# takes about 5 minutes (FAISS from source). PROFILE=debug installs what
# `make build` built instead.
PREFIX ?= /usr/local
PROFILE ?= release
CAPI_VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' host/capi/Cargo.toml)
CAPI_PACKAGES := -p oodtool-capi -p oodtool-knn -p oodtool-fm -p oodtool-ensemble
install-capi: deps
	@echo "building liboodtool_c and the plugins ($(PROFILE))"
	$(if $(filter release,$(PROFILE)),$(CARGO) build --release --locked $(CAPI_PACKAGES),$(MAKE) --no-print-directory build)
	install -d $(PREFIX)/include $(PREFIX)/lib/pkgconfig $(PREFIX)/lib/oodtool/plugins
	install -m 644 host/capi/include/oodtool.h $(PREFIX)/include/
	install -m 755 target/$(PROFILE)/liboodtool_c.so $(PREFIX)/lib/
	install -m 644 target/$(PROFILE)/liboodtool_c.a $(PREFIX)/lib/
	for p in $(PLUGINS); do install -m 755 target/$(PROFILE)/liboodtool_$$p.so $(PREFIX)/lib/oodtool/plugins/; done
	install -m 755 $(ORT_LIB) $(PREFIX)/lib/oodtool/libonnxruntime.so
	sed -e 's|@PREFIX@|$(PREFIX)|' -e 's|@VERSION@|$(CAPI_VERSION)|' host/capi/oodtool.pc.in > $(PREFIX)/lib/pkgconfig/oodtool.pc

# Release build of FAISS is a second 5-minute compile. The kNN-at-scale
# bench's real set: 4000 Dubins episodes (82k training transitions)
# encoded by lam10_zu4.
KNN_DUBINS := target/bench-data/dubins_latents.npz
$(KNN_DUBINS): | build
	$(DUBINS) generate --out target/bench-data/dubins --seed 7 --episodes 4000
	$(OODTOOL) encode --model $(LAM) --obs target/bench-data/dubins/train.npz --out $@

bench: deps $(PYENV)/bin/python fixtures python-package $(KNN_DUBINS)
	$(CARGO) build --release --locked -p oodtool-knn -p oodtool-fm -p oodtool-ensemble -p oodtool-capi
	OODTOOL_KNN_DUBINS=$(abspath $(KNN_DUBINS)) $(CARGO) bench --locked -p oodtool-tests
	$(CARGO) bench --locked -p oodtool-fm -p oodtool-ensemble --bench heldout
