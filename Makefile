# The two commands of the README:
#   make demo   fits, calibrates and evaluates a kNN detector on generated data
#   make test   runs the whole test suite
# Both install what they need first (Debian packages for FAISS and OpenBLAS).

CARGO ?= cargo
APT_PACKAGES := cmake g++ make pkg-config libopenblas-dev liblapack-dev
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
DEMO := target/demo
OODTOOL := target/debug/oodtool

.PHONY: deps build fixtures demo test lint bench

deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  $(SUDO) apt-get update && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y --no-install-recommends $$missing; \
	fi
	@command -v $(CARGO) >/dev/null || { echo "cargo not found: install Rust with rustup (https://rustup.rs)"; exit 1; }

# FAISS compiles from source on the first build (about 5 minutes on 2 cores).
build: deps
	$(CARGO) build --workspace --locked

fixtures: deps
	$(CARGO) build --locked --manifest-path tests/fixtures/Cargo.toml --target-dir target/fixtures

demo: build
	rm -rf $(DEMO) && mkdir -p $(DEMO)
	cd $(DEMO) && ../../$(OODTOOL) synth --out-prefix all --episodes 200 --steps 50 --dz 8
	cd $(DEMO) && ../../$(OODTOOL) split --data all.npz --by episode --fractions 0.7,0.15,0.15 --seed 0 --out-prefix d
	cd $(DEMO) && ../../$(OODTOOL) plugins
	cd $(DEMO) && ../../$(OODTOOL) fit --surrogate knn --train d_train.npz --out det --config k=20
	cd $(DEMO) && ../../$(OODTOOL) calibrate --detector det --data d_cal.npz --alpha 0.1 --alpha 0.05
	cd $(DEMO) && ../../$(OODTOOL) score --detector det --data d_test.npz --out scores.csv
	cd $(DEMO) && ../../$(OODTOOL) eval --detector det --id d_test.npz --ood all_ood.npz
	cd $(DEMO) && ../../$(OODTOOL) inspect det
	@echo "demo files are in $(DEMO)/"

test: build fixtures
	$(CARGO) test --workspace --locked

lint: deps
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings

# Release build of FAISS is a second 5-minute compile.
bench: deps
	$(CARGO) build --release --locked -p oodtool-knn
	$(CARGO) bench --locked -p oodtool-tests
