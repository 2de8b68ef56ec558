#!/usr/bin/env bash
# Compare the three speed benches of a base revision against the current checkout,
# built side by side and run alternately in one session (see usage below).
set -euo pipefail

usage() {
    cat <<'EOF'
usage: deploy/bench-against.sh BASE_REV [REPS]

Builds BASE_REV in a temporary git worktree under ${TMPDIR:-/tmp} (target dir
target/bench-against/base) and the current checkout, work tree as it is (target dir
target/bench-against/head; target/release is not touched), three bench binaries in
each:

  cargo bench --no-run -p pixelstage         --bench lockstep
  cargo bench --no-run -p pixelstage-motion  --bench servo
  cargo bench --no-run -p pixelstage-vision  --bench frame

then runs them alternately, base then head for each bench, REPS times (default 3),
each binary started with --bench from its package folder as cargo does. Prints the
median of each figure over the repetitions for base and head, head/base, and which
way is better; writes the same to target/bench-against/results.json (and a
markdown table to target/bench-against/table.md). Every run's output is kept in
target/bench-against/runs/.

  BASE_REV   any commit-ish (e.g. ee9ad76)
  REPS       repetitions of each bench on each side, >= 1 (default 3)

Environment:
  HEAD_REV=REV   build REV in a second worktree instead of the work tree (useful
                 while someone is editing the sources)

Note: the lockstep and servo benches write their own results under the source tree
they were built from (<tree>/target/bench-lockstep, <tree>/target/bench-servo), as
a plain `cargo bench` would; for the head side that is this checkout's target/.
EOF
}

die() { echo "bench-against: error: $*" >&2; exit 1; }
say() { echo "bench-against: $*" >&2; }

case ${1:-} in -h | --help) usage; exit 0 ;; esac
if [[ $# -lt 1 || $# -gt 2 ]]; then usage >&2; exit 2; fi
BASE_REV=$1
REPS=${2:-3}
[[ $REPS =~ ^[1-9][0-9]*$ ]] || die "REPS must be a positive integer, got '$REPS'"
for tool in git cargo jq python3; do
    command -v "$tool" >/dev/null || die "'$tool' is needed and not on PATH"
done

ROOT=$(git -C "$(dirname "${BASH_SOURCE[0]}")/.." rev-parse --show-toplevel) ||
    die "not inside the pixelstage git checkout"
cd "$ROOT"
BASE_SHA=$(git rev-parse --verify --quiet "$BASE_REV^{commit}") ||
    die "BASE_REV '$BASE_REV' is not a commit"

OUT=$ROOT/target/bench-against
RUNS=$OUT/runs
mkdir -p "$OUT"
rm -rf "$RUNS"
mkdir -p "$RUNS"

TMP=$(mktemp -d "${TMPDIR:-/tmp}/pixelstage-bench-against.XXXXXX")
WORKTREES=()
cleanup() {
    local rc=$? wt
    for wt in "${WORKTREES[@]}"; do
        if [[ -d $wt ]]; then
            git -C "$ROOT" worktree remove --force "$wt" ||
                echo "bench-against: could not remove worktree $wt (git worktree remove --force $wt)" >&2
        fi
    done
    rm -rf "$TMP"
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

add_worktree() { # REV DIR
    git -C "$ROOT" worktree add --detach --quiet "$2" "$1" >&2 ||
        die "git worktree add --detach $2 $1 failed"
    WORKTREES+=("$2")
}

# --- the two trees ---------------------------------------------------------------
BASE_TREE=$TMP/base
add_worktree "$BASE_SHA" "$BASE_TREE"
BASE_DESC="$(git rev-parse --short "$BASE_SHA") ($BASE_REV)"

if [[ -n ${HEAD_REV:-} ]]; then
    HEAD_SHA=$(git rev-parse --verify --quiet "$HEAD_REV^{commit}") ||
        die "HEAD_REV '$HEAD_REV' is not a commit"
    HEAD_TREE=$TMP/head
    add_worktree "$HEAD_SHA" "$HEAD_TREE"
    HEAD_DESC="$(git rev-parse --short "$HEAD_SHA") ($HEAD_REV, worktree)"
else
    HEAD_SHA=$(git rev-parse HEAD)
    HEAD_TREE=$ROOT
    HEAD_DESC="$(git rev-parse --short HEAD) (work tree)"
    if [[ -n $(git status --porcelain --untracked-files=no) ]]; then
        HEAD_DESC+=" with uncommitted changes"
        say "warning: the work tree has uncommitted changes; head includes them"
        git diff HEAD >"$RUNS/head-uncommitted.diff"
    fi
fi
say "base: $BASE_DESC    head: $HEAD_DESC    reps: $REPS"

# bench name -> package; bench -> results JSON it writes, relative to its tree
BENCHES=(lockstep servo frame)
declare -A PKG=([lockstep]=pixelstage [servo]=pixelstage-motion [frame]=pixelstage-vision)
declare -A JSON_OUT=([lockstep]=target/bench-lockstep/results.json
    [servo]=target/bench-servo/results.json [frame]=)
declare -A TREE=([base]=$BASE_TREE [head]=$HEAD_TREE)
declare -A EXE DIR

# --- build -------------------------------------------------------------------------
T_BUILD=$(date +%s)
for side in base head; do
    tdir=$OUT/$side
    for b in "${BENCHES[@]}"; do
        say "building $side: cargo bench --no-run -p ${PKG[$b]} --bench $b (CARGO_TARGET_DIR=$tdir)"
        msgs=$RUNS/build-$side-$b.jsonl
        if ! (cd "${TREE[$side]}" && CARGO_TARGET_DIR=$tdir \
            cargo bench --no-run --message-format=json -p "${PKG[$b]}" --bench "$b" >"$msgs"); then
            die "building bench '$b' of $side failed (tree ${TREE[$side]})"
        fi
        line=$(jq -c --arg n "$b" 'select(.reason == "compiler-artifact"
                and (.target.kind | index("bench")) and .target.name == $n
                and .executable != null)' "$msgs" | tail -n 1)
        [[ -n $line ]] || die "cargo reported no executable for bench '$b' of $side (see $msgs)"
        EXE[$side/$b]=$(jq -r .executable <<<"$line")
        DIR[$side/$b]=$(dirname "$(jq -r .manifest_path <<<"$line")")
        [[ -x ${EXE[$side/$b]} ]] || die "bench executable ${EXE[$side/$b]} is missing"
    done
done
say "built in $(($(date +%s) - T_BUILD)) s"

# --- extraction of the figures (python, one place) ----------------------------------
PY=$TMP/figures.py
cat >"$PY" <<'PYEOF'
import json, math, os, re, statistics, sys

def fail(msg):
    sys.exit(f"bench-against: error: {msg}")

def need(rx, text, what, path):
    m = re.search(rx, text, re.M)
    if not m:
        fail(f"{path}: line not found: {what} (pattern {rx!r})")
    return m

NUM = r"([0-9]+(?:\.[0-9]+)?)"

def extract(bench, out_path, json_path):
    """-> (figures {name: {value, unit, better}}, checks {name: value})"""
    text = open(out_path).read()
    js = json.load(open(json_path)) if json_path else None
    figs, checks = {}, {}
    def put(name, v, unit, better):
        figs[name] = {"value": float(v), "unit": unit, "better": better}
    if bench == "lockstep":
        full = need(rf"^\s*full run:\s+{NUM} simulated s per wall s", text,
                    "'full run: X simulated s per wall s'", out_path)
        barrier = need(rf"^\s*barrier only:\s+{NUM} simulated s per wall s", text,
                       "'barrier only: X simulated s per wall s'", out_path)
        track = need(rf"^\s*tracking error: RMS {NUM} um, max {NUM} um, measurements (\d+)",
                     text, "'tracking error: RMS ... measurements N'", out_path)
        if js is not None:
            put("lockstep: full run", js["full_sim_s_per_wall_s"], "sim s / wall s", "higher")
            put("lockstep: barrier only", js["barrier_only_sim_s_per_wall_s"], "sim s / wall s", "higher")
            rad = js["tracking_error_um"]["radial"]
            checks["lockstep tracking error RMS, um"] = rad["rms_um"]
            checks["lockstep tracking error max, um"] = rad["max_um"]
        else:
            put("lockstep: full run", full[1], "sim s / wall s", "higher")
            put("lockstep: barrier only", barrier[1], "sim s / wall s", "higher")
            checks["lockstep tracking error RMS, um"] = float(track[1])
            checks["lockstep tracking error max, um"] = float(track[2])
        checks["lockstep measurements received"] = int(track[3])
    elif bench == "servo":
        base = need(rf"^\s*baseline, Eq\. 12 difference equation only:\s+{NUM} ns", text,
                    "'baseline, Eq. 12 difference equation only: X ns'", out_path)
        cases = re.findall(rf"^\s{{2}}(\S.*?)\s+{NUM} ns\s+\(([0-9.]+)x baseline", text, re.M)
        if not cases:
            fail(f"{out_path}: no servo case line found ('NAME  X ns  (Yx baseline, ...)')")
        if js is not None:
            put("servo: baseline, Eq. 12 only", js["baseline_ns"], "ns / tick", "lower")
            for name, _, _ in cases:
                if name not in js:
                    fail(f"{json_path}: case '{name}' printed but not in the results JSON")
                put(f"servo: {name}", js[name]["ns"], "ns / tick", "lower")
        else:
            put("servo: baseline, Eq. 12 only", base[1], "ns / tick", "lower")
            for name, ns, _ in cases:
                put(f"servo: {name}", ns, "ns / tick", "lower")
    elif bench == "frame":
        heads = list(re.finditer(r"^(\w+), frame (\d+)x(\d+), (\d+) frames, median per frame:", text, re.M))
        if not heads:
            fail(f"{out_path}: line not found: 'PATTERN, frame WxH, N frames, median per frame:'")
        missing = {"Crosshair", "Checker"} - {h[1] for h in heads}
        if missing:
            fail(f"{out_path}: no section for pattern(s) {sorted(missing)} "
                 "('PATTERN, frame WxH, N frames, median per frame:')")
        for i, h in enumerate(heads):
            sec = text[h.end(): heads[i + 1].start() if i + 1 < len(heads) else len(text)]
            p = h[1]
            r = need(rf"^\s*render \(camera model and sensor\):\s+{NUM} us \(optics {NUM} us\)", sec,
                     f"{p}: 'render (camera model and sensor): X us (optics Y us)'", out_path)
            put(f"frame {p}: render", r[1], "us / frame", "lower")
            put(f"frame {p}: optics (part of render)", r[2], "us / frame", "lower")
            for label, key in [("paper's method, full-frame search", "full-frame search"),
                               ("paper's method, tracking", "tracking"),
                               ("model fit from the tracked result", "model fit")]:
                m = need(rf"^\s*{re.escape(label)}:\s+{NUM} us", sec, f"{p}: '{label}: X us'", out_path)
                put(f"frame {p}: {key}", m[1], "us / frame", "lower")
    else:
        fail(f"unknown bench {bench}")
    return figs, checks

def report(runs_dir, reps, out_json, out_md, meta):
    order, data, checks = [], {}, {}
    for bench in ["lockstep", "servo", "frame"]:
        for r in range(1, reps + 1):
            for side in ["base", "head"]:
                f = json.load(open(os.path.join(runs_dir, f"{side}-{bench}-{r}.fig.json")))
                for name, v in f["figures"].items():
                    if name not in data:
                        order.append(name)
                        data[name] = {"unit": v["unit"], "better": v["better"], "base": [], "head": []}
                    data[name][side].append(v["value"])
                for name, v in f["checks"].items():
                    checks.setdefault(name, {"base": [], "head": []})[side].append(v)
    rows = []
    for name in order:
        d = data[name]
        if len(d["base"]) != reps or len(d["head"]) != reps:
            fail(f"figure '{name}' is missing from some runs (base {len(d['base'])}, head {len(d['head'])} of {reps})")
        b, h = statistics.median(d["base"]), statistics.median(d["head"])
        ratio = h / b if b else math.nan
        spread = max((max(v) - min(v)) / statistics.median(v) if statistics.median(v) else 0.0
                     for v in (d["base"], d["head"]))
        gain = (ratio - 1.0) if d["better"] == "higher" else (1.0 / ratio - 1.0)  # > 0: head better
        # runs alternate, so base run i and head run i saw about the same machine
        wins = sum(1 for x, y in zip(d["base"], d["head"])
                   if (y > x if d["better"] == "higher" else y < x))
        if abs(math.log(ratio)) <= spread or abs(ratio - 1) < 0.01:
            verdict = "within noise"
        else:
            verdict = "head better" if gain > 0 else "head worse"
        rows.append({"figure": name, "unit": d["unit"], "better": d["better"],
                     "base_median": b, "head_median": h, "head_over_base": ratio,
                     "head_gain_pct": 100 * gain, "run_spread_pct": 100 * spread,
                     "verdict": verdict, "pairs_head_better": f"{wins}/{reps}", "base_runs": d["base"], "head_runs": d["head"]})
    chk = []
    for name, v in checks.items():
        chk.append({"check": name, "base": v["base"], "head": v["head"],
                    "identical": len(set(map(repr, v["base"] + v["head"]))) == 1})
    res = dict(meta, reps=reps, figures=rows, checks=chk,
               note="medians over reps; head_over_base = head median / base median; "
                    "head_gain_pct > 0 means head is better in the figure's better direction; "
                    "run_spread_pct = larger of (max-min)/median over the base runs and the head runs; "
                    "pairs_head_better = in how many of the alternating (base i, head i) pairs head was better; "
                    "'within noise' if |ln ratio| <= that spread or the ratio is within 1 %")
    json.dump(res, open(out_json, "w"), indent=2)

    def fmt(x):
        return f"{x:.4g}" if abs(x) < 1000 else f"{x:.0f}"
    hdr = ["figure", "unit", "better", "base median", "head median", "head/base", "head vs base", "spread", "pairs head better", "reading"]
    tab = [[r["figure"], r["unit"], r["better"], fmt(r["base_median"]), fmt(r["head_median"]),
            f"{r['head_over_base']:.3f}",
            f"{abs(r['head_gain_pct']):.1f} % " + ("better" if r["head_gain_pct"] >= 0 else "worse"),
            f"{r['run_spread_pct']:.1f} %", r["pairs_head_better"], r["verdict"]] for r in rows]
    w = [max(len(str(x)) for x in col) for col in zip(hdr, *tab)]
    line = lambda cells: "  ".join(str(c).ljust(w[i]) if i < 3 or i == 9 else str(c).rjust(w[i])
                                   for i, c in enumerate(cells))
    print(f"base {meta['base']}  vs  head {meta['head']}, {reps} alternating reps, medians")
    print(line(hdr))
    print(line(["-" * x for x in w]))
    for t in tab:
        print(line(t))
    print()
    for c in chk:
        print(f"check {c['check']}: base {c['base']} head {c['head']} -> "
              + ("identical" if c["identical"] else "DIFFERENT"))
    with open(out_md, "w") as f:
        f.write("| " + " | ".join(hdr) + " |\n|" + "|".join("---" for _ in hdr) + "|\n")
        for t in tab:
            f.write("| " + " | ".join(t) + " |\n")

if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "extract":
        bench, out_path, json_path, dest = sys.argv[2:6]
        figs, checks = extract(bench, out_path, json_path or None)
        json.dump({"figures": figs, "checks": checks}, open(dest, "w"), indent=1)
    elif mode == "report":
        runs_dir, reps, out_json, out_md, meta = sys.argv[2:7]
        report(runs_dir, int(reps), out_json, out_md, json.loads(meta))
PYEOF

# --- run, alternating ------------------------------------------------------------
run_one() { # SIDE BENCH REP
    local side=$1 b=$2 r=$3 stem=$RUNS/$1-$2-$3 json="" marker
    marker=$TMP/marker-$side-$b-$r
    touch "$marker"
    say "rep $r/$REPS: $b, $side"
    local t0=$SECONDS
    if ! (cd "${DIR[$side/$b]}" && "${EXE[$side/$b]}" --bench >"$stem.out" 2>"$stem.err"); then
        tail -n 20 "$stem.err" >&2 || true
        die "bench '$b' of $side failed in rep $r (output in $stem.out, $stem.err)"
    fi
    echo "$((SECONDS - t0))" >"$stem.wall_s"
    if [[ -n ${JSON_OUT[$b]} ]]; then
        local src=${TREE[$side]}/${JSON_OUT[$b]}
        if [[ -f $src && $src -nt $marker ]]; then
            cp "$src" "$stem.json"
            json=$stem.json
        else
            say "warning: $b of $side did not write $src in this run; reading its printed lines instead"
        fi
    fi
    python3 "$PY" extract "$b" "$stem.out" "$json" "$stem.fig.json"
}

T_RUN=$(date +%s)
for ((r = 1; r <= REPS; r++)); do
    for b in "${BENCHES[@]}"; do
        for side in base head; do
            run_one "$side" "$b" "$r"
        done
    done
done
say "ran in $(($(date +%s) - T_RUN)) s"

META=$(jq -n --arg base "$BASE_DESC" --arg base_sha "$BASE_SHA" --arg head "$HEAD_DESC" \
    --arg head_sha "$HEAD_SHA" --arg host "$(uname -n)" --arg cpus "$(nproc)" \
    --arg load "$(cut -d' ' -f1-3 /proc/loadavg)" --arg date "$(date -u +%FT%TZ)" \
    '{base: $base, base_sha: $base_sha, head: $head, head_sha: $head_sha, host: $host,
      cpus: ($cpus | tonumber), loadavg_at_end: $load, date: $date}')
python3 "$PY" report "$RUNS" "$REPS" "$OUT/results.json" "$OUT/table.md" "$META"
say "results: $OUT/results.json, table: $OUT/table.md, runs: $RUNS"
