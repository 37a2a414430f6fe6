/* Test helper, loaded with LD_PRELOAD: kills the process (SIGKILL) just
 * before its Nth change to iceoryx2's files or shared memory
 * (PEDIGREE_KILL_AT=N), so a test can stop a process at every step of
 * creating, opening, cleaning up and removing services in turn, instead
 * of gambling on timing. With PEDIGREE_KILL_COUNT=FILE it writes, at exit,
 * how many such changes the process made. A change is a create, truncate,
 * write, chmod or unlink of a path (or an fd of a path) that contains
 * "iox2" or "iceoryx2". */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <fcntl.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <unistd.h>

static long kill_at = 0;
static long changes = 0;

__attribute__((constructor)) static void start(void) {
    const char *n = getenv("PEDIGREE_KILL_AT");
    if (n) kill_at = atol(n);
}

__attribute__((destructor)) static void report(void) {
    const char *path = getenv("PEDIGREE_KILL_COUNT");
    if (!path) return;
    FILE *out = fopen(path, "w");
    if (out) {
        fprintf(out, "%ld\n", changes);
        fclose(out);
    }
}

static int ours(const char *p) {
    return p && (strstr(p, "iox2") || strstr(p, "iceoryx2"));
}

static int ours_fd(int fd) {
    char link[64], target[4096];
    snprintf(link, sizeof link, "/proc/self/fd/%d", fd);
    ssize_t n = readlink(link, target, sizeof target - 1);
    if (n <= 0) return 0;
    target[n] = 0;
    return ours(target);
}

static void change(void) {
    changes++;
    if (kill_at > 0 && changes == kill_at) raise(SIGKILL);
}

#define REAL(ret, name, ...)                                  \
    static ret (*real)(__VA_ARGS__);                          \
    if (!real) real = (ret (*)(__VA_ARGS__))dlsym(RTLD_NEXT, name)

static int creates(int flags) { return flags & (O_CREAT | O_TRUNC); }

int open(const char *p, int flags, ...) {
    REAL(int, "open", const char *, int, ...);
    mode_t mode = 0;
    if (flags & (O_CREAT | O_TMPFILE)) {
        va_list ap;
        va_start(ap, flags);
        mode = va_arg(ap, int);
        va_end(ap);
    }
    if (creates(flags) && ours(p)) change();
    return real(p, flags, mode);
}

int open64(const char *p, int flags, ...) {
    REAL(int, "open64", const char *, int, ...);
    mode_t mode = 0;
    if (flags & (O_CREAT | O_TMPFILE)) {
        va_list ap;
        va_start(ap, flags);
        mode = va_arg(ap, int);
        va_end(ap);
    }
    if (creates(flags) && ours(p)) change();
    return real(p, flags, mode);
}

int openat(int dir, const char *p, int flags, ...) {
    REAL(int, "openat", int, const char *, int, ...);
    mode_t mode = 0;
    if (flags & (O_CREAT | O_TMPFILE)) {
        va_list ap;
        va_start(ap, flags);
        mode = va_arg(ap, int);
        va_end(ap);
    }
    if (creates(flags) && ours(p)) change();
    return real(dir, p, flags, mode);
}

int shm_open(const char *name, int flags, mode_t mode) {
    REAL(int, "shm_open", const char *, int, mode_t);
    if (creates(flags) && ours(name)) change();
    return real(name, flags, mode);
}

int shm_unlink(const char *name) {
    REAL(int, "shm_unlink", const char *);
    if (ours(name)) change();
    return real(name);
}

int unlink(const char *p) {
    REAL(int, "unlink", const char *);
    if (ours(p)) change();
    return real(p);
}

int rmdir(const char *p) {
    REAL(int, "rmdir", const char *);
    if (ours(p)) change();
    return real(p);
}

int mkdir(const char *p, mode_t mode) {
    REAL(int, "mkdir", const char *, mode_t);
    if (ours(p)) change();
    return real(p, mode);
}

int rename(const char *from, const char *to) {
    REAL(int, "rename", const char *, const char *);
    if (ours(from) || ours(to)) change();
    return real(from, to);
}

int chmod(const char *p, mode_t mode) {
    REAL(int, "chmod", const char *, mode_t);
    if (ours(p)) change();
    return real(p, mode);
}

int fchmod(int fd, mode_t mode) {
    REAL(int, "fchmod", int, mode_t);
    if (ours_fd(fd)) change();
    return real(fd, mode);
}

int ftruncate(int fd, off_t len) {
    REAL(int, "ftruncate", int, off_t);
    if (ours_fd(fd)) change();
    return real(fd, len);
}

int ftruncate64(int fd, off_t len) {
    REAL(int, "ftruncate64", int, off_t);
    if (ours_fd(fd)) change();
    return real(fd, len);
}

ssize_t write(int fd, const void *buf, size_t n) {
    REAL(ssize_t, "write", int, const void *, size_t);
    if (fd > 2 && ours_fd(fd)) change();
    return real(fd, buf, n);
}
