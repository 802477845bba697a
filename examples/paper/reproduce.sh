#!/bin/sh
# The reduced reproduction of docs/reproduction.md, step by step:
#   reproduce.sh run OUT       run every reduced campaign into OUT/<spec> (resumable)
#   reproduce.sh report OUT    one report per family (the radii's folders merged)
#   reproduce.sh numbers OUT   print the page's numbers from the reports' summary.json
# Needs meander on PATH and jq.
set -eu
what=${1:?usage: reproduce.sh run|report|numbers OUT}
out=${2:?usage: reproduce.sh run|report|numbers OUT}
specs=$(dirname "$0")/reduced

# merge NAME FOLDER...: one results and one task-curves document of several campaigns,
# and the report of them in OUT/report-NAME.
merge() {
    name=$1
    shift
    for d in "$@"; do
        meander results --dir "$out/$d" --format json >"$out/$d.results.json"
        meander results --dir "$out/$d" --format task-curves >"$out/$d.tasks.json"
    done
    (cd "$out" && jq -s --arg c "$name" '{schema: .[0].schema, campaign: $c, points: (map(.points) | add)}' \
        $(for d in "$@"; do printf '%s.results.json ' "$d"; done) >"$name.results.json")
    (cd "$out" && jq -s '{schema: .[0].schema, tasks: (map(.tasks) | add), points: (map(.points) | add)}' \
        $(for d in "$@"; do printf '%s.tasks.json ' "$d"; done) >"$name.tasks.json")
    meander report --results "$out/$name.results.json" --tasks "$out/$name.tasks.json" --out "$out/report-$name"
}

case $what in
run)
    for s in walk-R1 brackets-R1 walk-R0.5 walk-R2 brackets-R0.5 brackets-R2 d-vs-density map; do
        meander run "$specs/$s.toml" --workers 2 --dir "$out/$s"
    done
    ;;
report)
    merge brackets brackets-R0.5 brackets-R1 brackets-R2
    merge walk walk-R0.5 walk-R1 walk-R2
    for s in d-vs-density map; do
        if [ -d "$out/$s" ]; then meander report --dir "$out/$s" --out "$out/report-$s"; fi
    done
    ;;
numbers)
    echo "events per campaign:"
    for s in walk-R1 brackets-R1 walk-R0.5 walk-R2 brackets-R0.5 brackets-R2 d-vs-density map; do
        if [ -d "$out/$s" ]; then echo "  $s: $(meander status --dir "$out/$s" --format json | jq .events)"; fi
    done
    echo "n*_m(R) located (brackets):"
    jq -r '.transitions.meandering[] | "  R = \(.radius): " + (if .density then
        "\(.density) +- \(.err) vs \(.predicted): \(.comparison.difference_sigmas) sigma, \(100 * .comparison.relative_difference) %"
        else "not located: \(.reason)" end)' "$out/report-brackets/summary.json"
    echo "n*_m(R): each side's fit and the sides' agreement (brackets):"
    jq -c '.transitions.meandering[] | {radius, consistency,
        sides: [.sides[] | {quantity, fit: (.fit | if . then {density, err, exponent, exponent_err} else null end), reason}]}' \
        "$out/report-brackets/summary.json"
    echo "d_w per radius (walk):"
    jq -r '.walk_dimension[] | "  R = \(.radius) at n* = \(.density): " + (if .d_w then
        "\(.d_w) +- \(.err), window \(.t_window), \(.tasks) mobile of \(.tasks_total) tasks" else .reason end)' \
        "$out/report-walk/summary.json"
    echo "d_w combined, z, mu (walk):"
    jq -c '.exponents_measured | {d_w, z, mu, reason}' "$out/report-walk/summary.json"
    echo "drift of gamma_inf across each d_w window (walk):"
    jq -c '.walk_dimension[] | {radius, drift: .detail.drift}' "$out/report-walk/summary.json"
    echo "MSD maximum and gamma below 0.581 at the walk points (walk):"
    jq -c '.landmarks[] | {radius, near_transition, msd_maximum, gamma_below_magneto}' "$out/report-walk/summary.json"
    for s in d-vs-density map; do
        f=$out/report-$s/summary.json
        if [ -f "$f" ]; then
            echo "n*_c located ($s):"
            jq -c '.transitions.localization | {density, err, reason, comparison, consistency}' "$f"
            jq -c '.transitions.localization.per_radius[] | {radius, density, err, reason}' "$f"
            echo "n*_m(R) located ($s):"
            jq -c '.transitions.meandering[] | {radius, density, err, reason, comparison}' "$f"
            echo "D(n*) with jackknife errors per radius ($s):"
            jq -c 'reduce (.points[] | select(.jackknife.d)) as $p ({}; .["R = \($p.radius)"] += [[$p.density, $p.jackknife.d]])' "$f"
            echo "largest D and significant maxima of D(n*) per radius ($s):"
            jq -c '.landmarks[] | {radius, largest: .d_largest, maxima: [.d_maxima[].x]}' "$f"
        fi
    done
    ;;
*)
    echo "usage: reproduce.sh run|report|numbers OUT" >&2
    exit 2
    ;;
esac
