# lqrrepro: setup, tests, and the reproduction itself.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The CPU build, from local disk here; a bare "torch" would pull a multi-GB CUDA build.
TORCH_PIN := torch==2.13.0

.PHONY: setup test test-all lint bench clean

# The worked example of a task plug-in (docs/tasks.md) too: its tests run in the default suite.
EXAMPLE_TASKS := examples/acrobot

$(BIN)/lqrrepro: pyproject.toml $(addsuffix /pyproject.toml,$(EXAMPLE_TASKS))
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q "$(TORCH_PIN)"
	$(BIN)/pip install -q -e ".[dev,postgres]"
	$(BIN)/pip install -q --no-deps $(addprefix -e ,$(EXAMPLE_TASKS))
	touch $(BIN)/lqrrepro

setup: $(BIN)/lqrrepro

test: setup
	$(BIN)/python -m pytest -q

test-all: setup
	$(BIN)/python -m pytest -q -m ""

lint: setup
	$(BIN)/ruff check lqrrepro tests bench examples
	$(BIN)/ruff format --check lqrrepro tests bench examples docs

clean:
	rm -rf $(VENV) build *.egg-info

# ---- results -------------------------------------------------------------------------------------
PAPER_RECIPE ?= paper
PAPER_DB ?= sqlite:///lqrrepro.db
PAPER_FLAGS ?=
# PAPER_FLAGS=--allow-partial shows a table while runs are still missing

.PHONY: paper-figures paper reproduce demo

paper-figures: setup
	$(BIN)/lqrrepro --db $(PAPER_DB) table --recipe $(PAPER_RECIPE) $(PAPER_FLAGS) > paper/results.tex.tmp \
	  && mv paper/results.tex.tmp paper/results.tex || { rm -f paper/results.tex.tmp; exit 1; }
	$(BIN)/lqrrepro --db $(PAPER_DB) compare --recipe $(PAPER_RECIPE) --format latex $(PAPER_FLAGS) \
	  > paper/comparison.tex.tmp && mv paper/comparison.tex.tmp paper/comparison.tex \
	  || { rm -f paper/comparison.tex.tmp; exit 1; }
	$(BIN)/lqrrepro --db $(PAPER_DB) figures --recipe $(PAPER_RECIPE) --out paper/figures

paper:
	@command -v pdflatex >/dev/null 2>&1 || { echo "make paper needs pdflatex: install TeX Live, e.g. sudo apt-get install texlive-latex-base texlive-latex-recommended (macOS: brew install --cask basictex)"; exit 1; }
	cd paper && pdflatex -interaction=nonstopmode -halt-on-error reproduction.tex >/dev/null && pdflatex -interaction=nonstopmode -halt-on-error reproduction.tex >/dev/null || { echo "pdflatex failed: see paper/reproduction.log"; exit 1; }
	@echo "wrote paper/reproduction.pdf"

# The main job: queue the full paper sweep (idempotent), work it with one process per core (resuming
# whatever was done or checkpointed before), then regenerate the table, the comparison and the figures.
JOBS ?= $(shell nproc)
reproduce: setup
	$(BIN)/lqrrepro --db $(PAPER_DB) queue --all --recipe $(PAPER_RECIPE)
	$(BIN)/lqrrepro --db $(PAPER_DB) work -j $(JOBS)
	$(MAKE) paper-figures PAPER_RECIPE=$(PAPER_RECIPE) PAPER_DB=$(PAPER_DB)

# A reduced sweep (recipes/demo.toml) with the same outputs under demo/.
DEMO_DB ?= sqlite:///demo/demo.db
demo: setup
	mkdir -p demo/figures
	$(BIN)/lqrrepro --db $(DEMO_DB) queue --all --recipe demo
	$(BIN)/lqrrepro --db $(DEMO_DB) work -j $(JOBS) --checkpoint-dir demo/checkpoints
	$(BIN)/lqrrepro --db $(DEMO_DB) table --recipe demo > demo/results.tex
	$(BIN)/lqrrepro --db $(DEMO_DB) table --recipe demo --format markdown > demo/results.md
	$(BIN)/lqrrepro --db $(DEMO_DB) compare --recipe demo --format markdown > demo/comparison.md
	$(BIN)/lqrrepro --db $(DEMO_DB) figures --recipe demo --out demo/figures

# ---- sensitivity studies (docs/sensitivity.md) ----------------------------------------------------
# A study's last steps: work its queue (database $(1)), export it to $(3) with recipe $(2) resolved
# (recipe.json) and the commit that ran it (commit.txt); checkpoints in $(4).
define work_and_export
	$(BIN)/lqrrepro --db $(1) work -j $(JOBS) --checkpoint-dir $(4)
	$(BIN)/lqrrepro --db $(1) export $(3)
	$(BIN)/python -c 'import json; from lqrrepro.recipe import load_recipe; \
	  print(json.dumps(load_recipe("$(2)").to_dict(), indent=1))' > $(3)/recipe.json
	git rev-parse HEAD > $(3)/commit.txt
endef

# The DDPG study: every grid point of recipes/sensitivity-ddpg.toml's runs, worked, exported with the
# resolved recipe and the commit under results/sensitivity-ddpg/. About an hour of 2 cores.
SENS_DB ?= sqlite:///sensitivity-ddpg.db
SENS_DIR := results/sensitivity-ddpg
SENS_Q = $(BIN)/lqrrepro --db $(SENS_DB) queue --recipe sensitivity-ddpg --env pendulum --seeds 0-4
SENS_KEYS := ddpg.actor_learning_rate pendulum.protocol.ddpg_target_interval ddpg.warmup_transitions \
	replay.batch_size:replay.updates_per_step dqn.learning_rate ddpg.target_init

.PHONY: sensitivity-ddpg sensitivity-tables bf16-pendulum bf16-tables bf16-page
sensitivity-ddpg: setup
	$(SENS_Q) --variant DDPG --variant DQN
	$(SENS_Q) --variant DDPG --grid ddpg.actor_learning_rate=1e-3,3e-4
	$(SENS_Q) --variant DDPG --grid pendulum.protocol.ddpg_target_interval=10
	$(SENS_Q) --variant DDPG --grid ddpg.warmup_transitions=64
	$(SENS_Q) --variant DDPG --grid replay.batch_size:replay.updates_per_step=64:1
	$(SENS_Q) --variant DQN --grid dqn.learning_rate=3e-3
	$(SENS_Q) --variant DDPG --grid ddpg.target_init=copy
	$(call work_and_export,$(SENS_DB),sensitivity-ddpg,$(SENS_DIR),sensitivity-checkpoints)

# The tables of docs/sensitivity.md, from the committed CSVs alone (no database, no rerun).
sensitivity-tables: setup
	@for key in $(SENS_KEYS); do echo "### $$key"; echo; \
	  $(BIN)/lqrrepro sensitivity --from-export $(SENS_DIR) --recipe $(SENS_DIR)/recipe.json --key $$key \
	  || exit 1; echo; done
	@for opt in "--rise-at first" "--threshold pendulum=-1100" "--threshold pendulum=-1200" "--threshold pendulum=-1500"; do \
	  echo "### pendulum.protocol.ddpg_target_interval, read with $$opt"; echo; \
	  $(BIN)/lqrrepro sensitivity --from-export $(SENS_DIR) --recipe $(SENS_DIR)/recipe.json \
	  --key pendulum.protocol.ddpg_target_interval $$opt || exit 1; echo; done

# The bf16 study (issue 9): DQN and DDPG on the pendulum, 300 learning episodes, 10 seeds, fp32 (the
# recipe's own runs) and bf16 matrix products; exported with the recipe and the commit under
# results/bf16-pendulum/. `queue --dry-run` with the same arguments prints its wall time on this machine.
BF16_DB ?= sqlite:///bf16-pendulum.db
BF16_DIR := results/bf16-pendulum
BF16_Q = $(BIN)/lqrrepro --db $(BF16_DB) queue --recipe bf16-pendulum --variant DQN --variant DDPG \
	--env pendulum --seeds 0-9 --grid network.matmul_precision=fp32,bf16

bf16-pendulum: setup
	$(BF16_Q)
	$(call work_and_export,$(BF16_DB),bf16-pendulum,$(BF16_DIR),bf16-checkpoints)

# Its tables (rise and end performance per precision, each bf16 row tested against fp32), from the CSVs:
# the recipe's reading (end = last 10 % of the tests) and issue 9's (end = the last 10 tests).
bf16-tables: setup
	@echo "#### Table 1's reading (end performance: the last 10 % of each run's tests)"; echo
	@$(BIN)/lqrrepro sensitivity --from-export $(BF16_DIR) --recipe $(BF16_DIR)/recipe.json \
	  --key network.matmul_precision
	@echo; echo "#### End performance over each run's last 10 tests"; echo
	@$(BIN)/lqrrepro sensitivity --from-export $(BF16_DIR) --recipe $(BF16_DIR)/recipe.json \
	  --key network.matmul_precision --end-tests 10

# docs/bf16.md's generated block, from those tables.
bf16-page: setup
	$(BIN)/python bench/fill_page.py docs/bf16.md bf16-tables -- $(MAKE) -s bf16-tables

# The learned-dynamics rules study (issue 21, item 5): recipes/ld-rules.toml, DQN-LQR-LD on the pendulum at
# 300 learning episodes, 3 seeds, with and without GRL's zero-gain rule and sample store; exported with the
# recipe and the commit under results/ld-rules/ (about 15 minutes of 2 cores). Its page: docs/ld-rules.md.
LD_DB ?= sqlite:///ld-rules.db
LD_DIR := results/ld-rules
LD_KEY := learned_dynamics.zero_gain_random:learned_dynamics.memory_rule

.PHONY: ld-rules ld-rules-tables ld-rules-page
ld-rules: setup
	$(BIN)/lqrrepro --db $(LD_DB) queue --recipe ld-rules --all
	$(BIN)/lqrrepro --db $(LD_DB) queue --recipe ld-rules --all \
	  --grid $(LD_KEY)=false:recent,true:recent,false:relevance
	$(call work_and_export,$(LD_DB),ld-rules,$(LD_DIR),ld-rules-checkpoints)

ld-rules-tables: setup
	@$(BIN)/lqrrepro sensitivity --from-export $(LD_DIR) --recipe $(LD_DIR)/recipe.json --key $(LD_KEY)
	@echo; $(BIN)/python bench/ld_gains_table.py $(LD_DIR)

ld-rules-page: setup
	$(BIN)/python bench/fill_page.py docs/ld-rules.md ld-rules-tables -- $(MAKE) -s ld-rules-tables

# Grid studies beside the Table 1 campaign (issue 21, item 5): one grid point of the paper recipe on some of
# its cells, seeds 0-2, at full length; the recipe's own point is the campaign's runs (same run keys). The
# export holds the new runs only; the tables read it and the campaign's export as one (`--from-export`
# twice; no database, no rerun): `sensitivity --seeds 0-2` and each cell's pooled end tests.
# $(1) database, $(2) export, $(3) the selection (queue/sensitivity options), $(4) KEY=VALUE, $(5) checkpoints
define grid_study
	$(BIN)/lqrrepro --db $(1) queue --recipe paper $(3) --seeds 0-2 --grid $(4)
	nice -n 19 $(BIN)/lqrrepro --db $(1) work -j $(STUDY_JOBS) --cohort 3 --checkpoint-dir $(5) \
	  $(if $(HOURS),--for $(HOURS)h)
	$(BIN)/lqrrepro --db $(1) export --traces last $(2)
	$(call export_provenance,$(2),paper)
endef
# $(1) the study's exports (read after the campaign's), $(2) the selection, $(3) KEY
define grid_study_tables
	@$(BIN)/lqrrepro sensitivity --from-export $(CAMPAIGN_EXPORT) $(foreach e,$(1),--from-export $(e)) \
	  --recipe paper $(2) --seeds 0-2 --key $(3)
	@echo; $(BIN)/python bench/end_tests_table.py $(3) --from-export $(CAMPAIGN_EXPORT) \
	  $(foreach e,$(1),--from-export $(e)) $(2) --seeds 0-2
endef
STUDY_JOBS ?= 1
# HOURS=2.5 bounds a study's work as the campaign's (`work --for`): what is cut resumes from its checkpoints
# at the next `make <study>` in the same checkout, since its database and checkpoints stay there.

# The DQN reward scale: the paper's table gives 0.1 on the pendulum and decisions.md applies it to both
# algorithms; GRL's DQN at c883b9e6 applies none (grl-facts.md 3.1). DQN and DQN-LQR-A with the scale at 1.
# About 45 min of one core beside the campaign. Page: docs/dqn-reward-scale.md.
RS_DB ?= sqlite:///dqn-reward-scale.db
RS_DIR := results/dqn-reward-scale
RS_KEY := pendulum.protocol.reward_scale
RS_SELECT := --variant DQN --variant DQN-LQR-A --env pendulum
# the same question on the cart-pole, where plain DQN rises 3x sooner than published: a DQN-only setting
# (DDPG's scale is GRL's too) moves DQN's rise and not DDPG's, as a threshold cannot. About an hour of one core.
RSC_DB ?= sqlite:///dqn-reward-scale-cartpole.db
RSC_DIR := results/dqn-reward-scale-cartpole
RSC_KEY := cartpole.protocol.reward_scale
RSC_SELECT := --variant DQN --env cartpole

# The DQN target copy interval on the cart-pole: GRL's only DQN config (the pendulum's) copies the target
# every 1000 minibatch updates; the paper states no interval and GRL ships no cart-pole DQN config. A longer
# interval moves DQN's value targets more slowly, and only DQN's. DQN, DQN-LQR and DQN-LQR-A at 4000 (does
# it move the whole DQN column, which rises sooner than published in every cell?), and plain DQN at 4000
# unscaled, seeds 0-2. About 2 h 35 min of one core quiet by `queue --dry-run` (4 cohorts; 3 h 56 min of
# worker time beside the campaign); STUDY_JOBS=2 halves it. Page: docs/dqn-target-interval.md.
TI_DB ?= sqlite:///dqn-target-interval.db
TI_DIR := results/dqn-target-interval
TI_KEY := dqn.target_interval
TI_SELECT := --variant DQN --variant DQN-LQR --variant DQN-LQR-A --env cartpole

# plain DQN at 4000 with GRL's unscaled DQN target as well (the scale alone is results/dqn-reward-scale-cartpole/)
TI_BOTH := $(TI_KEY):$(RSC_KEY)

.PHONY: dqn-target dqn-target-tables dqn-target-page
dqn-target: setup
	$(BIN)/lqrrepro --db $(TI_DB) queue --recipe paper --variant DQN --env cartpole --seeds 0-2 \
	  --grid $(TI_BOTH)=4000:1.0
	$(call grid_study,$(TI_DB),$(TI_DIR),$(TI_SELECT),$(TI_KEY)=4000,dqn-target-checkpoints)

# the 2 x 2 of interval and scale on plain DQN: three exports read as one
dqn-target-tables: setup
	$(call grid_study_tables,$(TI_DIR) $(RSC_DIR),$(TI_SELECT),$(TI_BOTH))

# a block whose study has no export yet keeps its "Not yet run" line
dqn-target-page: setup
	if [ -f $(TI_DIR)/manifest.json ]; then $(BIN)/python bench/fill_page.py docs/dqn-target-interval.md \
	  dqn-target-tables -- $(MAKE) -s dqn-target-tables; fi

# The abstract option's action slot: decisions.md's neutral constant against GRL's split discretizer, which
# puts LQR(s) there (embedding.abstract_action_slot). DQN-LQR-A and DQN-LQR-A-LD with "lqr". About an hour
# of one core.
# Page: docs/dqn-abstract-slot.md.
AS_DB ?= sqlite:///dqn-abstract-slot.db
AS_DIR := results/dqn-abstract-slot
AS_KEY := embedding.abstract_action_slot
AS_SELECT := --variant DQN-LQR-A --variant DQN-LQR-A-LD --env pendulum

.PHONY: dqn-scale dqn-scale-tables dqn-scale-cartpole dqn-scale-cartpole-tables dqn-scale-page dqn-slot dqn-slot-tables dqn-slot-page
dqn-scale: setup
	$(call grid_study,$(RS_DB),$(RS_DIR),$(RS_SELECT),$(RS_KEY)=1.0,dqn-scale-checkpoints)

dqn-scale-tables: setup
	$(call grid_study_tables,$(RS_DIR),$(RS_SELECT),$(RS_KEY))

dqn-scale-cartpole: setup
	$(call grid_study,$(RSC_DB),$(RSC_DIR),$(RSC_SELECT),$(RSC_KEY)=1.0,dqn-scale-cartpole-checkpoints)

dqn-scale-cartpole-tables: setup
	$(call grid_study_tables,$(RSC_DIR),$(RSC_SELECT),$(RSC_KEY))

# a block whose study has no export yet keeps its "Not yet run" line
dqn-scale-page: setup
	$(BIN)/python bench/fill_page.py docs/dqn-reward-scale.md dqn-scale-tables -- $(MAKE) -s dqn-scale-tables
	if [ -f $(RSC_DIR)/manifest.json ]; then $(BIN)/python bench/fill_page.py docs/dqn-reward-scale.md \
	  dqn-scale-cartpole-tables -- $(MAKE) -s dqn-scale-cartpole-tables; fi

dqn-slot: setup
	$(call grid_study,$(AS_DB),$(AS_DIR),$(AS_SELECT),$(AS_KEY)=lqr,dqn-slot-checkpoints)

dqn-slot-tables: setup
	$(call grid_study_tables,$(AS_DIR),$(AS_SELECT),$(AS_KEY))

dqn-slot-page: setup
	$(BIN)/python bench/fill_page.py docs/dqn-abstract-slot.md dqn-slot-tables -- $(MAKE) -s dqn-slot-tables


# The discount where the paper's table and GRL's shipped configs differ (issue 21, item 5). The table gives
# gamma 0.99 / 0.97 / 0.99 and decisions.md follows it. GRL's only cart-pole network config,
# cfg/cart_pole/replay_ddpg_tensorflow_sincos.yaml, has 0.99 (grl-facts.md, "gamma"; no DQN cart-pole config
# exists): plain DQN at 0.99 on the cart-pole, whose rise is 3x faster than published (cartpole-gamma).
# GRL's pendulum DQN config, cfg/pendulum/replay_q_tensorflow_sincos.yaml, has 0.97: plain DQN at 0.97 on
# the pendulum, whose end tests scatter wider than the paper's (pendulum-gamma). Seeds 0-2 each; about an
# hour and 25 min of one core, more beside the campaign. Page: docs/discount.md.
CG_DB ?= sqlite:///cartpole-gamma.db
CG_DIR := results/cartpole-gamma
CG_KEY := cartpole.protocol.gamma
CG_SELECT := --variant DQN --env cartpole
PG_DB ?= sqlite:///pendulum-gamma.db
PG_DIR := results/pendulum-gamma
PG_KEY := pendulum.protocol.gamma
PG_SELECT := --variant DQN --env pendulum

.PHONY: cartpole-gamma cartpole-gamma-tables pendulum-gamma pendulum-gamma-tables discount-page
cartpole-gamma: setup
	$(call grid_study,$(CG_DB),$(CG_DIR),$(CG_SELECT),$(CG_KEY)=0.99,cartpole-gamma-checkpoints)

cartpole-gamma-tables: setup
	$(call grid_study_tables,$(CG_DIR),$(CG_SELECT),$(CG_KEY))

pendulum-gamma: setup
	$(call grid_study,$(PG_DB),$(PG_DIR),$(PG_SELECT),$(PG_KEY)=0.97,pendulum-gamma-checkpoints)

pendulum-gamma-tables: setup
	$(call grid_study_tables,$(PG_DIR),$(PG_SELECT),$(PG_KEY))

# a block whose study has no export yet keeps its "Not yet run" line
discount-page: setup
	if [ -f $(CG_DIR)/manifest.json ]; then $(BIN)/python bench/fill_page.py docs/discount.md \
	  cartpole-gamma-tables -- $(MAKE) -s cartpole-gamma-tables; fi
	if [ -f $(PG_DIR)/manifest.json ]; then $(BIN)/python bench/fill_page.py docs/discount.md \
	  pendulum-gamma-tables -- $(MAKE) -s pendulum-gamma-tables; fi

# The end performance read from the learning episodes (issue 21, item 5: the seed spread). The paper's
# "mean of the cumulative episode reward over the last 10% of the episodes" may mean all episodes (91 per
# run) where decisions.md reads test episodes (10 per run). Some of the campaign's cells run again at the
# recipe's own point (the same run keys: their test returns must be the campaign's, bit for bit), now with
# each learning episode's return in their diagnostics: the pendulum's DQN and DQN-LQR-A, and the cart-pole's
# DQN, whose rise disagrees. About 1 h 40 min of one core. Page: docs/end-episodes.md.
EE_DB ?= sqlite:///end-episodes.db
EE_DIR := results/end-episodes
EE_SELECT ?= --variant DQN --variant DQN-LQR-A --env pendulum --seeds 0-2
EE_SELECT_2 ?= --variant DQN --env cartpole --seeds 0-2

.PHONY: end-episodes end-episodes-tables end-episodes-page
end-episodes: setup
	$(BIN)/lqrrepro --db $(EE_DB) queue --recipe paper $(EE_SELECT)
	$(BIN)/lqrrepro --db $(EE_DB) queue --recipe paper $(EE_SELECT_2)
	# a later part resumes: the committed export's runs fill their queued rows in place
	if [ -f $(EE_DIR)/manifest.json ]; then $(BIN)/lqrrepro --db $(EE_DB) import $(EE_DIR); fi
	$(BIN)/lqrrepro --db $(EE_DB) retry --recipe paper > /dev/null
	nice -n 19 $(BIN)/lqrrepro --db $(EE_DB) work -j $(STUDY_JOBS) --cohort 3 --checkpoint-dir end-episodes-checkpoints
	$(BIN)/lqrrepro --db $(EE_DB) export --traces last $(EE_DIR)
	$(call export_provenance,$(EE_DIR),paper)

end-episodes-tables: setup
	@$(BIN)/python bench/end_episodes_table.py $(EE_DIR) --campaign $(CAMPAIGN_EXPORT)

end-episodes-page: setup
	$(BIN)/python bench/fill_page.py docs/end-episodes.md end-episodes-tables -- $(MAKE) -s end-episodes-tables


# ---- Table 1 reproduced (issue 21): docs/reproduction.md -----------------------------------------
# Its generated block (progress, Table 1 beside the published cells, claims, Kendall tau, Figure 3, the
# threshold study) and its figures (docs/figures/reproduction/), from the committed campaign export
# alone: no database, no rerun. REPRO_DIR=... REPRO_SEEDS=... read another export.
REPRO_DIR ?= results/paper-seeds0-4
REPRO_SEEDS ?= 0-4

.PHONY: reproduction-page
reproduction-page: setup
	$(BIN)/python bench/fill_page.py docs/reproduction.md reproduction -- $(BIN)/python bench/reproduction_page.py \
	  $(REPRO_DIR) --seeds $(REPRO_SEEDS) --figures docs/figures/reproduction --link figures/reproduction \
	  --explanations docs/disagreements.toml

# ---- the same numbers on every CPU (issue 20): this machine against the pinned returns -------------
# Whether the default (AVX2-pinned) kernels give this CPU the bits tests/data/pinned_returns.json and the
# campaign's export were made with (an AMD EPYC, AVX2), whether each library's own pick does, and what
# the pin costs here (engine rows pinned and native against the same unpinned reference, one run).
.PHONY: cpu-check
cpu-check: setup
	$(BIN)/python -c 'from lqrrepro.kernels import cpu_model, cpu_isa, kernel_path; \
	  print(cpu_model(), "|", cpu_isa(), "|", kernel_path())'
	$(BIN)/pytest -q -p no:cacheprovider tests/test_pinned_returns.py tests/test_kernels.py
	LQRREPRO_KERNELS=native $(BIN)/pytest -q -p no:cacheprovider tests/test_pinned_returns.py \
	  || echo "cpu-check: the native kernels give other bits on this CPU than the pinned returns"
	$(BIN)/lqrrepro verify $(CAMPAIGN_EXPORT) --runs 3 --tests 2
	$(BIN)/python bench/bench_learn.py --sizes 1,3 --paths real --rounds 3 --kernels avx2,native

# ---- the Table 1 campaign (issue 21): seeds 0-4 of all 36 cells, in parts ------------------------
# One part: queue seeds 0-2 of every cell and then seeds 3-4 into a local database (idempotent; queue
# order: the cart-pole first, then the flyer, then the pendulum; then the DDPG target-interval grid
# below), import the committed export (idempotent; its runs fill their queued rows in place, so a run
# queued anew, e.g. after a fix re-keyed it, keeps its place), work niced within HOURS (work --for: no
# cohort is claimed that the measured rates say cannot finish; at the end the running ones checkpoint),
# and export again with each run's last trace, the resolved recipe and the commits that ran the runs
# (traces and diagnostics gzipped: at 180 runs their plain text alone would pass 20 MB).
# Claim order (CAMPAIGN_ORDER): the partly done runs, then every run of seeds 0-2 in queue order (the
# table's 3-seed cells, then the grid, whose answer decides whether the DDPG cells need a recipe of their
# own; then the flyer's DQN grid), then seeds 3-4. The database and the checkpoints live in
# CAMPAIGN_DIR, outside the checkout, so a stopped part resumes there. In the background:
#     nohup make campaign HOURS=2.5 > campaign.log 2>&1 &
HOURS ?= 2.5
CAMPAIGN_DIR ?= $(HOME)/.cache/lqrrepro/campaign
CAMPAIGN_DB ?= sqlite:///$(CAMPAIGN_DIR)/campaign.db
CAMPAIGN_EXPORT := results/paper-seeds0-4
CAMPAIGN_COHORT ?= 3
CAMPAIGN_ORDER ?= --seeds 0-2 --then-rest
# Issue 21 item 5: DDPG's soft target update every 10 minibatches (the pendulum's published rise) against
# GRL's shipped 50 (cart-pole, pendulum) and 100 (flyer), seeds 0-2, queued after the table's runs and
# claimed after the table's seeds 0-2 (CAMPAIGN_ORDER); the pendulum's at full length settles its end,
# which docs/sensitivity.md's 300-episode runs cannot; the pendulum's DDPG-LQR and DDPG-LQR-IA too (part
# 14: they rise 3-4x late like plain DDPG, and DDPG-LQR ends low on every seed), at seeds 0-4 (part 15:
# at 3 seeds a rank test cannot go below p 0.1; seeds 3-4 are claimed with the table's). Grid runs have
# their own run keys: the table and the page never read them; `lqrrepro sensitivity --from-export results/paper-seeds0-4 --key cartpole.protocol.ddpg_target_interval`.
CAMPAIGN_TARGET_INTERVAL ?= 10
# Issue 21 item 5, the flyer's DQN column (no seed of plain DQN or DQN-LQR-IA rose; their greedy policies
# collapse to crashing out, docs/flyer.md): DQN's target copy every 4000 minibatch updates against the
# pendulum config's 1000, the value that moved the cart-pole's DQN rises towards the paper's
# (docs/dqn-target-interval.md), seeds 0-2, queued and claimed after the DDPG grid;
# `lqrrepro sensitivity --from-export results/paper-seeds0-4 --key dqn.target_interval`.
CAMPAIGN_DQN_TARGET_INTERVAL ?= 4000
# Issue 21 item 5, the pendulum's DDPG-LQR end (-838 against -728): in 3 of 5 last tests the policy holds
# the pendulum still outside the capture box and the LQR never acts (docs/reproduction.md, "The capture box
# in the last test"); session 21 queues GRL's bootstrap through the sMDP pseudo-end against the paper's
# absorbing end, seeds 0-2; `lqrrepro sensitivity --from-export results/paper-seeds0-4 --key
# embedding.capture_terminal_absorbing`. Part 16: that was not it (the holds stay short of the box);
# session 22 queues the capture box's size, a 0.4 rad box (the paper gives none; 0.1 rad is GRL's
# sarsa_pid region) that every observed hold (0.14-0.36 rad) falls inside, seeds 0-2; part 17: there
# DDPG-LQR's end agrees with the paper's, so the learned-model twin DDPG-LQR-LD and DQN-LQR (whose end
# agrees at 0.1: is a wider box compatible with it?) are queued at the same box, seeds 0-2;
# `lqrrepro sensitivity --from-export results/paper-seeds0-4 --key pendulum.capture.half_width`.
CAMPAIGN_CAPTURE_BOX ?= [0.4,3.141592653589793]
# Issue 21 item 5, the flyer's DDPG end (-15.3 against -5.1; its flights wander far from the goal, and the
# target interval is not it, part 16): the flyer's exit as terminal absorbing, the value that brought
# DDPG-LQR-IA's end near the paper's (docs/flyer.md, grid-c), on plain DDPG, seeds 0-2 (session 22);
# `lqrrepro sensitivity --from-export results/paper-seeds0-4 --key flyer.exit_absorbing`.
# Issue 21 item 5, the flyer's DDPG capture rises (DDPG-LQR 3567 +- 3322 s against 8840 +- 1585 s): each is
# the capture box reached three tests in a row (docs/flyer.md, "When the capture runs rise"), so the box's
# size, which the paper does not give (decisions.md's |x|,|y| <= 0.1, |theta| <= 0.2, |x_dot|,|y_dot| <= 0.5,
# |theta_dot| <= 1), may date the rise: a box of half that size in every coordinate, DDPG-LQR, seeds 0-2
# (session 24); `lqrrepro sensitivity --from-export results/paper-seeds0-4 --key flyer.capture.half_width`.
CAMPAIGN_FLYER_BOX ?= [0.05,0.05,0.1,0.25,0.25,0.5]
CAMPAIGN_L = $(BIN)/lqrrepro --db $(CAMPAIGN_DB)

.PHONY: campaign campaign-export campaign-left
campaign: setup
	mkdir -p $(CAMPAIGN_DIR)
	for seeds in 0-2 3-4; do for env in cartpole flyer pendulum; do \
	  $(CAMPAIGN_L) queue --all --env $$env --seeds $$seeds || exit 1; done; done
	for env in cartpole flyer; do $(CAMPAIGN_L) queue --variant DDPG --env $$env --seeds 0-2 \
	  --grid $$env.protocol.ddpg_target_interval=$(CAMPAIGN_TARGET_INTERVAL) || exit 1; done
	$(CAMPAIGN_L) queue --variant DQN --variant DQN-LQR-IA --env flyer --seeds 0-2 \
	  --grid dqn.target_interval=$(CAMPAIGN_DQN_TARGET_INTERVAL)
	$(CAMPAIGN_L) queue --variant DDPG --variant DDPG-LQR --variant DDPG-LQR-IA --env pendulum --seeds 0-4 \
	  --grid pendulum.protocol.ddpg_target_interval=$(CAMPAIGN_TARGET_INTERVAL)
	$(CAMPAIGN_L) queue --variant DDPG-LQR --env pendulum --seeds 0-2 \
	  --grid embedding.capture_terminal_absorbing=false
	$(CAMPAIGN_L) queue --variant DDPG-LQR --variant DDPG-LQR-LD --variant DQN-LQR --env pendulum \
	  --seeds 0-2 --grid 'pendulum.capture.half_width=$(CAMPAIGN_CAPTURE_BOX)'
	$(CAMPAIGN_L) queue --variant DDPG --env flyer --seeds 0-2 --grid flyer.exit_absorbing=true
	$(CAMPAIGN_L) queue --variant DDPG-LQR --env flyer --seeds 0-2 --grid 'flyer.capture.half_width=$(CAMPAIGN_FLYER_BOX)'
	# after the queue, so that its order holds: the export's runs fill the queued rows in place
	if [ -f $(CAMPAIGN_EXPORT)/manifest.json ]; then $(CAMPAIGN_L) import $(CAMPAIGN_EXPORT); fi
	nice -n 19 $(CAMPAIGN_L) work -j $(JOBS) --cohort $(CAMPAIGN_COHORT) --for $(HOURS)h \
	  --checkpoint-dir $(CAMPAIGN_DIR)/checkpoints $(CAMPAIGN_ORDER)
	$(MAKE) campaign-export

# An export built part by part ($(1)) with its resolved recipe $(2) (recipe.json) and the commits whose
# code ran its runs (commit.txt: the attempts' commits, in order, not the importing ones').
define export_provenance
	$(BIN)/python -c 'import json; from lqrrepro.recipe import load_recipe; \
	  print(json.dumps(load_recipe("$(2)").to_dict(), indent=1))' > $(1)/recipe.json
	$(BIN)/python -c 'import pandas as pd; a = pd.read_csv("$(1)/attempts.csv"); \
	  a = a[a.outcome != "imported"].dropna(subset=["git_commit"]); \
	  print("\n".join(a.groupby("git_commit", sort=False).size().index))' > $(1)/commit.txt
endef

campaign-export: setup
	$(CAMPAIGN_L) export --traces last --compress $(CAMPAIGN_EXPORT)
	$(call export_provenance,$(CAMPAIGN_EXPORT),paper)

# What the campaign has left, claim by claim, each priced at the rates its parts measured here from the
# steps its checkpoints leave, and the wall time on JOBS workers (work --dry-run: trains and changes nothing).
campaign-left: setup
	$(CAMPAIGN_L) work -j $(JOBS) --cohort $(CAMPAIGN_COHORT) --checkpoint-dir $(CAMPAIGN_DIR)/checkpoints \
	  $(CAMPAIGN_ORDER) --dry-run

# While a part runs, from the same checkout in a second shell: export every SNAPSHOT_MIN minutes and commit
# the export on this checkout's branch, so a machine lost mid-part (a preempted cloud machine; session 7's
# part 2 here) loses at most that much of the finished runs. Commits only when runs or tests changed; stops
# when the part's workers have.
#     nohup make campaign-snapshots > snapshots.log 2>&1 &
SNAPSHOT_MIN ?= 20
.PHONY: campaign-snapshots
campaign-snapshots: setup
	while pgrep -f "[l]qrrepro --db $(CAMPAIGN_DB) work" > /dev/null; do sleep $$(( $(SNAPSHOT_MIN) * 60 )); \
	  nice -n 19 $(MAKE) -s campaign-export || continue; \
	  git diff --quiet -- $(CAMPAIGN_EXPORT)/runs.csv $(CAMPAIGN_EXPORT)/test_episodes.csv && continue; \
	  git add $(CAMPAIGN_EXPORT) && git commit -q -m "campaign: snapshot export at $$(date -u +%H:%M) UTC" \
	  -- $(CAMPAIGN_EXPORT) && echo "$$(date -u +%H:%M) committed"; done

# ---- why the pendulum's DDPG-LQR holds short of the capture box (issue 21, item 5; docs/capture-hold.md) --
# The campaign's DDPG-LQR pendulum seed 0 again (bit-identical to the campaign's run; about 9 min of one
# core), keeping its last checkpoint in CAMPAIGN_DIR, and the same seed with GRL's bootstrap through the
# sMDP pseudo-end (the campaign's grid point); then each one's critic read at rest states beside the box
# and on its replay memory (bench/capture_probe.py; lqrrepro.analysis.probe.capture_probe) into
# results/capture-hold/<absorbing|bootstrap>/; capture-hold-page fills the page from those files alone.
CAPTURE_DIR := results/capture-hold
CAPTURE_RUN ?= $(CAMPAIGN_DIR)/capture-hold
CAPTURE_BOOTSTRAP := embedding.capture_terminal_absorbing=false
.PHONY: capture-hold capture-hold-page
capture-hold: setup
	mkdir -p $(CAPTURE_RUN)
	$(BIN)/lqrrepro run DDPG-LQR pendulum --seeds 0 --checkpoint-dir $(CAPTURE_RUN)/absorbing/ckpt \
	  --out $(CAPTURE_RUN)/absorbing/records.jsonl --quiet
	$(BIN)/lqrrepro run DDPG-LQR pendulum --seeds 0 --set $(CAPTURE_BOOTSTRAP) \
	  --checkpoint-dir $(CAPTURE_RUN)/bootstrap/ckpt --out $(CAPTURE_RUN)/bootstrap/records.jsonl --quiet
	$(BIN)/python bench/capture_probe.py probe $(CAPTURE_RUN)/absorbing --campaign $(CAMPAIGN_EXPORT) \
	  --out $(CAPTURE_DIR)/absorbing
	$(BIN)/python bench/capture_probe.py probe $(CAPTURE_RUN)/bootstrap --campaign $(CAMPAIGN_EXPORT) \
	  --set $(CAPTURE_BOOTSTRAP) --out $(CAPTURE_DIR)/bootstrap

# The critic against the greedy policy's own return over learning: plain DDPG and DDPG-LQR pendulum seed 0
# again (the campaign's run keys, bit for bit; a checkpoint every 20 s, which leaves the numbers as they are,
# each version hard-linked by bench/flyer_probe.py watch; 22-25 min each here, run in parallel beside
# the campaign), then each
# version's rest states (lqrrepro.analysis.probe.rest_values) into results/capture-hold/drift/.
CAPTURE_DRIFT_RUN ?= $(CAMPAIGN_DIR)/critic-drift
CAPTURE_DRIFT := DDPG DDPG-LQR
.PHONY: capture-drift
capture-drift: setup
	for v in $(CAPTURE_DRIFT); do mkdir -p $(CAPTURE_DRIFT_RUN)/$$v; done
	$(BIN)/python bench/flyer_probe.py watch $(foreach v,$(CAPTURE_DRIFT),$(CAPTURE_DRIFT_RUN)/$(v)/ckpt) \
	  --into $(foreach v,$(CAPTURE_DRIFT),$(CAPTURE_DRIFT_RUN)/$(v)/snaps) & watcher=$$!; \
	for v in $(CAPTURE_DRIFT); do $(BIN)/lqrrepro run $$v pendulum --seeds 0 \
	  --set protocol.checkpoint_interval_s=20 --checkpoint-dir $(CAPTURE_DRIFT_RUN)/$$v/ckpt \
	  --out $(CAPTURE_DRIFT_RUN)/$$v/records.jsonl --quiet || { kill $$watcher; exit 1; }; done; \
	sleep 6; kill $$watcher
	$(BIN)/python bench/capture_probe.py drift $(foreach v,$(CAPTURE_DRIFT),$(CAPTURE_DRIFT_RUN)/$(v)) \
	  --campaign $(CAMPAIGN_EXPORT) --every 3 --out $(CAPTURE_DIR)/drift

capture-hold-page: setup
	$(BIN)/python bench/fill_page.py docs/capture-hold.md capture-hold -- \
	  $(BIN)/python bench/capture_probe.py page $(CAPTURE_DIR)

# ---- when the flyer's DDPG capture runs rise (issue 21, item 5; docs/flyer.md, "When the capture runs
# rise") ---------------------------------------------------------------------------------------------------
# The campaign's DDPG-LQR flyer seeds again, each to just past its campaign rise (seed 2: 2072 s, seeds 0
# and 1: 3981 and 4649 s), and DDPG-LQR-LD's seeds that rose (0 and 2: 3522 and 2634 s); a run's length
# only decides where it stops, so the tests before are the campaign's, bit for bit, which the table
# checks; every test traced (the three runs took 6, 34 and 32 min here, in parallel beside the campaign).
# Then per test whether it entered the capture box (lqrrepro.analysis.capture.capture_entries) into
# results/flyer-capture-rise/.
FLYER_RISE_RUN ?= $(CAMPAIGN_DIR)/flyer-rise
FLYER_RISE_DIR := results/flyer-capture-rise
.PHONY: flyer-capture-rise flyer-capture-rise-page
flyer-capture-rise: setup
	mkdir -p $(FLYER_RISE_RUN)
	$(BIN)/lqrrepro run DDPG-LQR flyer --seeds 2 --steps 42000 --set protocol.trace_every=1 \
	  --out $(FLYER_RISE_RUN)/DDPG-LQR-s2.jsonl --quiet
	$(BIN)/lqrrepro run DDPG-LQR flyer --seeds 0-1 --steps 94000 --set protocol.trace_every=1 \
	  --out $(FLYER_RISE_RUN)/DDPG-LQR-s01.jsonl --quiet
	$(BIN)/lqrrepro run DDPG-LQR-LD flyer --seeds 0,2 --steps 72000 --set protocol.trace_every=1 \
	  --out $(FLYER_RISE_RUN)/DDPG-LQR-LD-s02.jsonl --quiet
	$(BIN)/python bench/capture_rise.py table $(FLYER_RISE_RUN)/DDPG-LQR-LD-s02.jsonl \
	  --campaign $(CAMPAIGN_EXPORT) --out $(FLYER_RISE_DIR)
	$(BIN)/python bench/capture_rise.py table $(FLYER_RISE_RUN)/DDPG-LQR-s2.jsonl \
	  $(FLYER_RISE_RUN)/DDPG-LQR-s01.jsonl --campaign $(CAMPAIGN_EXPORT) --out $(FLYER_RISE_DIR)
	$(MAKE) -s flyer-capture-rise-page

flyer-capture-rise-page: setup
	$(BIN)/python bench/fill_page.py docs/flyer.md flyer-capture-rise -- \
	  $(BIN)/python bench/capture_rise.py page $(FLYER_RISE_DIR)

# ---- the acrobot study (issue 23, item 5; docs/tasks.md) ---------------------------------------------
# The example plug-in task: DQN against DQN-LQR-IA and DDPG against DDPG-LQR-IA, seeds 0-2, at the
# example recipe's length (500 episodes), in its own database beside the campaign's, in parts as the
# campaign (import the committed export, queue, work niced within HOURS, export). It shares the cores with
# the Table 1 campaign: run it when that does not need them. Its table in docs/tasks.md: acrobot-table.
# acrobot.toml with the study's four variants
ACRO_RECIPE := examples/acrobot/acrobot-study.toml
ACRO_DB ?= sqlite:///$(CAMPAIGN_DIR)/acrobot.db
ACRO_EXPORT := results/acrobot
ACRO_L = $(BIN)/lqrrepro --db $(ACRO_DB)

.PHONY: acrobot-study acrobot-table
acrobot-study: setup
	mkdir -p $(CAMPAIGN_DIR)
	$(ACRO_L) queue --all --recipe $(ACRO_RECIPE) --seeds 0-2
	if [ -f $(ACRO_EXPORT)/manifest.json ]; then $(ACRO_L) import $(ACRO_EXPORT); fi
	nice -n 19 $(ACRO_L) work -j $(JOBS) --cohort 3 --for $(HOURS)h \
	  --checkpoint-dir $(CAMPAIGN_DIR)/acrobot-checkpoints
	$(ACRO_L) export --traces last $(ACRO_EXPORT)
	$(call export_provenance,$(ACRO_EXPORT),$(ACRO_RECIPE))

# docs/tasks.md's study table, from the committed export alone (no database, no rerun).
acrobot-table: setup
	$(BIN)/python bench/fill_page.py docs/tasks.md acrobot-study -- $(BIN)/lqrrepro table \
	  --from-export $(ACRO_EXPORT) --recipe $(ACRO_EXPORT)/recipe.json --format markdown --allow-partial
