// An outside allocation counter, preloaded into a process with LD_PRELOAD: counts the calls of
// malloc, calloc, realloc, posix_memalign, aligned_alloc and memalign, those of the process's
// main thread apart from all others' (the controller's loop runs on its main thread). The
// counts live in a shared file mapping (MALLOC_COUNT_FILE: two little-endian u64, main thread
// then other threads), so a script can sample them while the process runs, without signals
// and without the process's cooperation. Built and used by scripts/rt_alloc_check.sh.
//
// With MALLOC_COUNT_TRACE_AFTER=N, the main thread's allocations after its N-th print a
// backtrace to stderr (to find where they come from; backtrace's own allocations are not
// counted).
#define _GNU_SOURCE
#include <execinfo.h>
#include <stdio.h>
#include <fcntl.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdlib.h>
#include <sys/mman.h>
#include <sys/syscall.h>
#include <unistd.h>

extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);
extern void *__libc_memalign(size_t, size_t);

static _Atomic uint64_t before_mapping[2];
static _Atomic uint64_t *counts = before_mapping;
static uint64_t trace_after = UINT64_MAX;
static __thread int in_trace;

static void count(size_t size) {
    // The main thread's id is the process's id.
    int main_thread = syscall(SYS_gettid) == getpid();
    uint64_t seen = atomic_fetch_add_explicit(&counts[main_thread ? 0 : 1], 1, memory_order_relaxed);
    if (main_thread && seen >= trace_after && !in_trace) {
        in_trace = 1;
        void *frames[48];
        int depth = backtrace(frames, 48);
        char line[80];
        int len = snprintf(line, sizeof line, "malloc_count: allocation on the main thread: %zu bytes\n", size);
        (void)!write(2, line, len);
        backtrace_symbols_fd(frames, depth, 2);
        in_trace = 0;
    }
}

__attribute__((constructor)) static void map_counts(void) {
    const char *path = getenv("MALLOC_COUNT_FILE");
    const char *trace = getenv("MALLOC_COUNT_TRACE_AFTER");
    if (trace) trace_after = strtoull(trace, NULL, 10);
    if (!path) return;
    int fd = open(path, O_RDWR | O_CREAT | O_TRUNC, 0644);
    if (fd < 0 || ftruncate(fd, 4096) != 0) return;
    void *page = mmap(NULL, 4096, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    close(fd);
    if (page == MAP_FAILED) return;
    _Atomic uint64_t *mapped = page;
    mapped[0] = atomic_load(&before_mapping[0]);
    mapped[1] = atomic_load(&before_mapping[1]);
    counts = mapped;
}

void *malloc(size_t size) {
    count(size);
    return __libc_malloc(size);
}

void *calloc(size_t n, size_t size) {
    count(n * size);
    return __libc_calloc(n, size);
}

void *realloc(void *ptr, size_t size) {
    count(size);
    return __libc_realloc(ptr, size);
}

int posix_memalign(void **out, size_t align, size_t size) {
    count(size);
    void *p = __libc_memalign(align, size);
    if (!p) return 12; // ENOMEM
    *out = p;
    return 0;
}

void *aligned_alloc(size_t align, size_t size) {
    count(size);
    return __libc_memalign(align, size);
}

void *memalign(size_t align, size_t size) {
    count(size);
    return __libc_memalign(align, size);
}
