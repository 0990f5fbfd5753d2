# animgan: `make dataset` builds the bundled default corpus; `make test` runs the tests.
# Each target creates .venv and installs what it needs itself.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml web/package-lock.json | sha1sum | cut -c1-10)

.PHONY: venv dataset test bench bench-quick evaluate eval-stc eval-cgan robustness clean lint

$(STAMP): pyproject.toml web/package-lock.json
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,bench,train,video,ray,lint,web]'
	npm ci --prefix web --no-audit --no-fund --silent  # three.js for the pages (pinned by web/package-lock.json)
	rm -f $(VENV)/.installed-*
	touch $@

venv: $(STAMP)

# The default corpus: written by the project's own generator (it cannot ship third-party data),
# in every format animgan reads; then built into data/unified/ and validated.
dataset: venv
	$(BIN)/animgan sample -o data/sample
	$(BIN)/animgan build data/sample -o data/unified
	$(BIN)/animgan validate data/unified --fk
	$(BIN)/animgan info data/unified
	@echo "look at it in the browser: $(BIN)/animgan view data/unified --open"

test: venv
	$(BIN)/python -m pytest -q

bench: venv
	$(BIN)/python -m benchmarks.run

bench-quick: venv
	$(BIN)/python -m benchmarks.run --quick

# Bad inputs, fuzzing, kills and tampered shards at a larger scale than the tests; prints a report.
robustness: venv
	$(BIN)/python -m benchmarks.robustness_report

# The evaluation in the README, repeatable with one command (about 20 minutes on 2 CPU cores):
# a labelled corpus -> shards and stages -> STC-GAN and C-GAN (trained side by side, one core
# each) -> report in $(EVAL)/report-$(LABEL).  STC-GAN needs no labels, so one STC run serves
# every label field; rerunning resumes (incremental build, --resume: finished work is kept).
#   make evaluate                                  Bandai-Namco set 2, content labels
#   make evaluate LABEL=style                      the same corpus and STC run, style labels
#   make evaluate CORPUS=../shared/data/corpora/xia_style EVAL=runs/eval-xia LABEL=style
# Two reference sets (issue 33): the build's own test split, and a build of other takes of the
# same performers and motions (REFS: take 014 of the 829 more takes of Bandai-Namco set 2), whose
# near-duplicates of training clips are left out; tools/eval_table.py writes both tables.
CORPUS ?= ../shared/data/corpora/bandai_dataset-2
REFS   ?= $(wildcard ../shared/data/corpora/bandai_dataset-2-more/*_014.bvh)
EVAL   ?= runs/eval
LABEL  ?= label
EPOCHS ?= 30
TRAIN   = $(BIN)/animgan train $(EVAL)/data --epochs $(EPOCHS) --seed 0 --resume --no-progress
EVALUATE = $(BIN)/animgan evaluate $(EVAL)/stc --cgan-run $(EVAL)/cgan-$(LABEL) --shards $(EVAL)/data \
	--n-refs 50 --seed 0
evaluate: venv
	$(BIN)/animgan build $(CORPUS) -o $(EVAL)/data -q
	$(if $(REFS),$(BIN)/animgan build $(REFS) -o $(EVAL)/refs -q --stages none)
	$(MAKE) -j2 eval-stc eval-cgan
	$(EVALUATE) -o $(EVAL)/report-$(LABEL)
	$(if $(REFS),$(EVALUATE) --references $(EVAL)/refs -o $(EVAL)/report-$(LABEL)-other)
	$(BIN)/python tools/eval_table.py $(EVAL)/report-$(LABEL) $(if $(REFS),$(EVAL)/report-$(LABEL)-other)

eval-stc:
	$(TRAIN) -o $(EVAL)/stc --model stc > $(EVAL)/stc.log 2>&1 || (tail -n 20 $(EVAL)/stc.log; exit 1)

eval-cgan:
	$(TRAIN) -o $(EVAL)/cgan-$(LABEL) --model cgan --label-field $(LABEL) > $(EVAL)/cgan-$(LABEL).log 2>&1 \
		|| (tail -n 20 $(EVAL)/cgan-$(LABEL).log; exit 1)

# Pinned tools (the `lint` extra): ruff's rules and import order, the formatter, the import
# layers (tools/check_layers.py) and the type checker (tools/typecheck.py).
lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python tools/check_layers.py
	$(BIN)/python tools/typecheck.py

clean:
	rm -rf data/ bench-results/ .pytest_cache .hypothesis
