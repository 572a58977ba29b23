"""How far away memory is, now: the time of one dependent load (a pointer
chase through a random cyclic permutation of 64-byte lines, on huge pages
where Linux grants them) for working sets from 256 kB to 256 MB.

The event loop's cost at N = 100 000 (16-20 MB of records) depends on how
much of the shared L3 cache the machine's other tenants leave it: on this
project's machines (512 kB of L2 per core, 32 MB of L3 shared with other
tenants) a chase through 16 MB took 140-185 ns, a round trip to memory,
through a busy afternoon, one through 4 MB 19-155 ns and one through 1 MB
15-29 ns (benchmarks/RESULTS.md): the L3 left to us then held 2-4 MB.
Run it beside ``granular bench scaling`` to know which kind of moment a
figure comes from.

The chase is a small C program compiled with the C compiler Python was
built with, in a temporary folder.  Prints one JSON line per size.

    python benchmarks/cache_probe.py [--sizes-kb 256 1024 4096 ...] [--loads 20000000]
"""
import argparse
import json
import os
import subprocess
import sys
import sysconfig
import tempfile

SOURCE = r"""
#define _GNU_SOURCE
#include <stdio.h>
#include <stdlib.h>
#include <stdint.h>
#include <time.h>
#include <sys/mman.h>

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

/* xorshift64*: a permutation that does not depend on the C library's rand */
static uint64_t state = 88172645463325252ull;
static uint64_t next(void) {
    state ^= state >> 12; state ^= state << 25; state ^= state >> 27;
    return state * 2685821657736338717ull;
}

int main(int argc, char** argv) {
    long loads = atol(argv[1]);
    for (int s = 2; s < argc; s++) {
        size_t bytes = (size_t)atol(argv[s]) * 1024, n = bytes / 64;
        size_t huge = 2u << 20, alloc = (bytes + huge - 1) / huge * huge;
        size_t* a = aligned_alloc(huge, alloc);
        size_t* perm = malloc(n * sizeof(size_t));
        if (!a || !perm || n < 2) { fprintf(stderr, "size %s kB: no memory\n", argv[s]); return 1; }
#ifdef MADV_HUGEPAGE
        madvise(a, alloc, MADV_HUGEPAGE);
#endif
        for (size_t i = 0; i < n; i++) perm[i] = i;
        for (size_t i = n - 1; i > 0; i--) {
            size_t j = next() % (i + 1), t = perm[i];
            perm[i] = perm[j]; perm[j] = t;
        }
        for (size_t i = 0; i < n; i++) a[perm[i] * 8] = perm[(i + 1) % n] * 8;
        size_t p = 0;
        for (size_t i = 0; i < n; i++) p = a[p];         /* touch every line once */
        double t0 = now();
        for (long i = 0; i < loads; i++) p = a[p];
        double t1 = now();
        printf("%s %.2f %zu\n", argv[s], (t1 - t0) / loads * 1e9, p & 1);
        free(a);
        free(perm);
    }
    return 0;
}
"""

DEFAULT_SIZES_KB = (256, 1024, 2048, 4096, 8192, 16384, 32768, 262144)


def compile_probe(folder: str) -> str:
    """Compile the chase in ``folder``; returns the executable's path."""
    cc = (sysconfig.get_config_var("CC") or "cc").split()
    src = os.path.join(folder, "chase.c")
    exe = os.path.join(folder, "chase")
    with open(src, "w") as f:
        f.write(SOURCE)
    subprocess.run(cc + ["-O2", "-o", exe, src], check=True)
    return exe


def probe(sizes_kb, loads: int, folder: str | None = None) -> list[dict]:
    """One record per size: ``size_kb`` and ``ns_per_load``."""
    for s in sizes_kb:
        if not (isinstance(s, int) and s >= 1):
            raise ValueError(f"sizes_kb: {s!r} is not a positive whole number of kB")
    if not (isinstance(loads, int) and loads >= 1):
        raise ValueError(f"loads = {loads!r}: a positive whole number is required")
    if folder is None:
        with tempfile.TemporaryDirectory() as tmp:
            return probe(sizes_kb, loads, tmp)
    exe = compile_probe(folder)
    out = subprocess.run([exe, str(loads)] + [str(s) for s in sizes_kb],
                         capture_output=True, text=True, check=True).stdout
    rows = []
    for line in out.strip().splitlines():
        size, ns, _ = line.split()
        rows.append({"size_kb": int(size), "ns_per_load": float(ns)})
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes-kb", type=int, nargs="+", default=list(DEFAULT_SIZES_KB),
                   help="working sets, kB")
    p.add_argument("--loads", type=int, default=20_000_000, help="dependent loads per size")
    args = p.parse_args(argv)
    try:
        rows = probe(args.sizes_kb, args.loads)
    except ValueError as e:
        p.error(str(e))
    for r in rows:
        print(json.dumps(r), flush=True)


if __name__ == "__main__":
    sys.exit(main())
