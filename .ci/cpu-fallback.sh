# Sourced by .ci/run and .ci/test. The workspace builds for x86-64-v3
# (.cargo/config.toml), build scripts included, so on a CPU without it even the
# build stops with SIGILL: there, build for baseline x86-64 instead (the same
# results, slower; the README says so). RUSTFLAGS set by the caller is kept.
if [ "$(uname -m)" = x86_64 ] && [ -z "${RUSTFLAGS+set}" ]; then
    cpu_flags=" $(grep -m1 '^flags' /proc/cpuinfo | cut -d: -f2) "
    cpu_missing=""
    for f in avx avx2 bmi1 bmi2 fma f16c movbe abm xsave cx16 lahf_lm popcnt ssse3 sse4_1 sse4_2; do
        case "$cpu_flags" in *" $f "*) ;; *) cpu_missing="$cpu_missing $f" ;; esac
    done
    if [ -n "$cpu_missing" ]; then
        printf 'ci: this CPU lacks%s (x86-64-v3): building for baseline x86-64\n' "$cpu_missing" >&2
        export RUSTFLAGS="-C target-cpu=x86-64"
    fi
    unset cpu_flags cpu_missing f
fi
