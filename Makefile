# sculpt: mesh + style -> URScript, one pattern rule per stage so make redoes only what is stale.
#   make pipeline [EXAMPLE=head]   every stage on examples/$(EXAMPLE)/, into build/$(EXAMPLE)/
#   make test                      the whole test suite
#   make bench                     benchmarks -> bench/results/*.json
#   make studio [EXAMPLE=head]     design examples/$(EXAMPLE)/ in the browser (PORT=8080)
#   make clean                     remove build/ (the venv stays; make distclean removes it too)

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SCULPT := $(BIN)/sculpt
EXAMPLE ?= tile
B      := build/$(EXAMPLE)
V      ?=
# the stages' commands are echoed with V set (e.g. V=-v: every command and every iteration);
# without it each stage says what it made in a line, its warnings and errors name the stage
Q      := $(if $(V),,@)

.PHONY: all pipeline test bench clean distclean venv golden examples docs studio
.SECONDEXPANSION:
.DELETE_ON_ERROR:
# every artefact of a run is kept (users version them), none is an intermediate to delete (the
# stages write atomically: a failed one leaves the artefact it would replace whole, or none)
.PRECIOUS: build/%/patches.npz build/%/reach.npz build/%/toolpaths.npz build/%/poses.npz build/%/trajectory.npz build/%/timed.npz \
	build/%/program.script build/%/initial/carved.ply build/%/final/carved.ply build/%/optimise/parts.mk

all: pipeline

# The venv is (re)made when missing or older than pyproject.toml.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

# --- the stages -------------------------------------------------------------
MESHES = $$(wildcard examples/$$*/*.off examples/$$*/*.obj examples/$$*/*.stl examples/$$*/*.ply examples/$$*/*.glb)

build/%/patches.npz: examples/%/design.json $(MESHES) $(STAMP)
	$(Q)$(SCULPT) decompose $(V) --design $< -o $@

# the reach map: which faces the cell holds the tool on clear, and why the others not (reach.png beside it)
build/%/reach.npz: build/%/patches.npz examples/%/cell.json examples/%/design.json $(STAMP)
	$(Q)$(SCULPT) reach $(V) --patches $< --cell examples/$*/cell.json --design examples/$*/design.json -o $@

build/%/toolpaths.npz: build/%/patches.npz examples/%/design.json examples/%/cell.json $(STAMP)
	$(Q)$(SCULPT) init-paths $(V) --patches $< --design examples/$*/design.json --cell examples/$*/cell.json -o $@

build/%/poses.npz: build/%/toolpaths.npz examples/%/design.json examples/%/cell.json $(STAMP)
	$(Q)$(SCULPT) tool-directions $(V) --toolpaths $< --design examples/$*/design.json --cell examples/$*/cell.json -o $@

# optimise, one target per patch, then the merge: build/X/optimise/<patch id>.npz (+ <id>-report.json).
# The ids of the patches that have paths are known once poses.npz exists: build/X/optimise/parts.mk
# lists them (make remakes it, and reads it again, whenever poses.npz is newer; also under make -n).
# Patch k is optimised on the workpiece with patches 0..k-1 cut (the workpiece order is fixed by the
# patch ids, not by the order make runs them in), so the parts are independent and make -j2 runs two at
# once; the merge joins them in id order into the trajectory the whole run gives, bit for bit.
# --reuse: a part whose own inputs (its paths, the mesh, the patches before it, cell.json) did not
# change when poses.npz did is kept, not optimised again (see patch_inputs_sha256 in trajectory.v1).
build/%/optimise/parts.mk: build/%/poses.npz $(STAMP)
	$(Q)ids=$$($(SCULPT) optimise -q --list-patches --poses $<) && mkdir -p $(@D) && \
	  { printf 'OPTIMISE_PARTS_$* :='; for i in $$ids; do printf ' build/$*/optimise/%s.npz' $$i; done; echo; } > $@

# goals that need no per-patch list (reading it would run decompose .. tool-directions to make it)
NO_PARTS_GOALS := clean distclean venv test bench golden docs examples studio \
	build/%/patches.npz build/%/reach.npz build/%/toolpaths.npz build/%/poses.npz build/%/initial/carved.ply \
	build/%/optimise/parts.mk
GOALS := $(filter-out $(NO_PARTS_GOALS),$(or $(MAKECMDGOALS),all))
PART_EXAMPLES := $(sort $(if $(filter all pipeline,$(GOALS)),$(EXAMPLE)) \
	$(foreach g,$(filter build/%,$(GOALS)),$(word 2,$(subst /, ,$(g)))))
include $(foreach e,$(PART_EXAMPLES),build/$(e)/optimise/parts.mk)

define OPTIMISE_PART
build/$(1)/optimise/%.npz: build/$(1)/poses.npz build/$(1)/patches.npz examples/$(1)/cell.json $$(STAMP)
	$$(Q)$$(SCULPT) optimise $$(V) --reuse --patch-id $$* --patches build/$(1)/patches.npz --poses $$< --cell examples/$(1)/cell.json -o $$@
endef
$(foreach e,$(PART_EXAMPLES),$(eval $(call OPTIMISE_PART,$(e))))

# named here, so not intermediates: one that is missing is made again (a part deleted to have it
# optimised again is), even when what it leads to is up to date
$(foreach e,$(PART_EXAMPLES),$(OPTIMISE_PARTS_$(e)) $(addprefix build/$(e)/,patches.npz toolpaths.npz poses.npz \
	trajectory.npz timed.npz)):

build/%/trajectory.npz: $$(OPTIMISE_PARTS_$$*) build/%/poses.npz build/%/patches.npz examples/%/cell.json $(STAMP)
	$(Q)$(SCULPT) optimise $(V) --merge $(OPTIMISE_PARTS_$*) --patches build/$*/patches.npz --poses build/$*/poses.npz --cell examples/$*/cell.json -o $@

build/%/timed.npz: build/%/trajectory.npz examples/%/cell.json $(STAMP)
	$(Q)$(SCULPT) retime $(V) --trajectory $< --cell examples/$*/cell.json -o $@

build/%/program.script: build/%/timed.npz build/%/patches.npz examples/%/cell.json $(STAMP)
	$(Q)$(SCULPT) export-urscript $(V) --timed $< --patches build/$*/patches.npz --cell examples/$*/cell.json -o $@

# the previews: the untouched area split by the reach map into what the cell cannot reach and what it
# reaches but the tool never came near
build/%/initial/carved.ply: build/%/poses.npz build/%/patches.npz build/%/reach.npz examples/%/cell.json $(STAMP)
	$(Q)$(SCULPT) simulate $(V) --patches build/$*/patches.npz --cell examples/$*/cell.json --poses $< --reach build/$*/reach.npz -o $@

build/%/final/carved.ply: build/%/timed.npz build/%/patches.npz build/%/reach.npz examples/%/cell.json $(STAMP)
	$(Q)$(SCULPT) simulate $(V) --patches build/$*/patches.npz --cell examples/$*/cell.json --timed $< --reach build/$*/reach.npz -o $@

# ends with a table per patch and where the program, the MCAP log (open it in Foxglove), the
# previews and the reports are
pipeline: $(B)/program.script $(B)/initial/carved.ply $(B)/final/carved.ply
	@$(SCULPT) summary $(B)

# --- the studio: a local web app editing examples/$(EXAMPLE)/design.json
PORT ?= 8080
studio: $(STAMP)
	$(Q)$(SCULPT) studio $(V) examples/$(EXAMPLE) --port $(PORT)

# --- benchmarks ---------------------------------------------------------------
bench: $(STAMP)
	mkdir -p bench/results
	$(BIN)/python -m bench.run

# --- golden artefacts of the small end-to-end case (tests/golden/): regenerate and print what changed
golden: $(STAMP)
	$(BIN)/python -m tests.golden.refresh

# --- the README's field reference, generated from schemas/ (a test fails when it is stale)
docs: $(STAMP)
	$(BIN)/python -c "import pathlib, sculpt.core.schemadoc as d; p = pathlib.Path('README.md'); p.write_text(d.splice(p.read_text()))"

# --- regenerate the procedural example meshes
examples: $(STAMP)
	for g in examples/*/generate.py; do $(BIN)/python $$g; done

clean:
	rm -rf build

distclean: clean
	rm -rf $(VENV)
