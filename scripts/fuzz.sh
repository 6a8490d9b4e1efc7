#!/usr/bin/env bash
# Coverage-guided fuzzing of every reader and parser (fuzz/targets.py) with atheris.
#   scripts/fuzz.sh [SECONDS]        each harness for SECONDS (default 60), corpus kept in .fuzz/corpus/
#   scripts/fuzz.sh --smoke          CI: each harness for 1,000 inputs from its seeds (fresh corpus, seeded)
#   FUZZ_TARGETS="mcap ring" scripts/fuzz.sh 30    only these harnesses
# Figures per run are appended to .fuzz/stats.tsv (date, target, inputs, cov, ft, corpus, seconds, result);
# the table printed at the end sums the inputs of every run so far. .fuzz/ is outside git (.gitignore).
# Exit status: 1 if any harness found a crash (its input is in .fuzz/crashes/TARGET/), else 0.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
targets=${FUZZ_TARGETS:-$($PY -c 'import sys; sys.path.insert(0, "fuzz"); import targets; print(" ".join(targets.TARGETS))')}
mode=time; secs=60
if [ "${1:-}" = "--smoke" ]; then mode=smoke; elif [ -n "${1:-}" ]; then secs=$1; fi
mkdir -p .fuzz/logs .fuzz/crashes
[ -f .fuzz/stats.tsv ] || printf 'date\ttarget\tinputs\tcov\tft\tcorpus\tseconds\tresult\n' > .fuzz/stats.tsv
status=0
for t in $targets; do
  mkdir -p ".fuzz/crashes/$t"
  if [ $mode = smoke ]; then
    corpus=$(mktemp -d); flags=(-runs=1000 -seed=1)
  else
    corpus=".fuzz/corpus/$t"; flags=(-max_total_time="$secs")
  fi
  log=".fuzz/logs/$t.log"
  t0=$(date +%s.%N)
  nice $PY fuzz/run.py "$t" "$corpus" "${flags[@]}" -timeout=30 -rss_limit_mb=3072 -print_final_stats=1 \
       -artifact_prefix=".fuzz/crashes/$t/" > "$log" 2>&1
  rc=$?
  t1=$(date +%s.%N)
  last=$(grep -E '^#[0-9]+' "$log" | tail -1)
  inputs=$(grep -oP 'stat::number_of_executed_units:\s*\K[0-9]+' "$log" || echo "${last%%[!#0-9]*}" | tr -d '#')
  cov=$(echo "$last" | grep -oP 'cov: \K[0-9]+'); ft=$(echo "$last" | grep -oP 'ft: \K[0-9]+')
  corp=$(echo "$last" | grep -oP 'corp: \K[0-9]+')
  result=ok; [ $rc -ne 0 ] && { result=CRASH; status=1; }
  printf '%s\t%s\t%s\t%s\t%s\t%s\t%.0f\t%s\n' "$(date -u +%FT%TZ)" "$t" "${inputs:-0}" "${cov:-}" "${ft:-}" \
         "${corp:-}" "$(echo "$t1 - $t0" | bc)" "$result" | tee -a .fuzz/stats.tsv
  [ $result = CRASH ] && grep -A30 -m1 'Uncaught Python exception\|Traceback' "$log" | head -40
  [ $mode = smoke ] && rm -rf "$corpus"
done
echo
echo "all runs so far (.fuzz/stats.tsv): inputs and seconds summed over runs, highest cov/ft, runs that crashed"
awk -F'\t' 'NR > 1 { n[$2] += $3; s[$2] += $7; if ($4 + 0 > c[$2]) c[$2] = $4; if ($5 + 0 > f[$2]) f[$2] = $5
                     if ($8 == "CRASH") k[$2]++ }
            END { for (t in n) printf "  %-16s %10d inputs %7d s  cov %5d  ft %5d  crashed runs %d\n",
                                      t, n[t], s[t], c[t], f[t], k[t] }' .fuzz/stats.tsv | sort
exit $status
