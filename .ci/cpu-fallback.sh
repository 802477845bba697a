# Sourced by .ci/run and .ci/test. The workspace builds for x86-64-v3
# (.cargo/config.toml), build scripts included, so on a CPU without it even the
# build stops with SIGILL: there, build for baseline x86-64 instead (the same
# results, slower; the README says so). RUSTFLAGS set by the caller is kept. Whether
# the CPU (and the kernel) support x86-64-v3 is glibc's dynamic loader's verdict,
# the one it uses to pick its own libraries.
if [ "$(uname -m)" = x86_64 ] && [ -z "${RUSTFLAGS+set}" ]; then
    if ! /lib64/ld-linux-x86-64.so.2 --help 2>/dev/null | grep -q 'x86-64-v3 (supported'; then
        printf 'ci: the dynamic loader does not report x86-64-v3 support: building for baseline x86-64\n' >&2
        export RUSTFLAGS="-C target-cpu=x86-64"
    fi
fi
