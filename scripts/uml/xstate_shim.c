/*
 * xstate_shim.c - LD_PRELOAD shim that lets user-mode Linux (UML, linux.uml)
 * run on hosts whose XSAVE area is larger than the buffer UML uses.
 *
 * Problem: the ptrace-based UML (Debian bookworm 6.1um, trixie 6.12um) keeps
 * each guest task's FPU/SIMD state in a fixed buffer (2696 bytes on x86-64:
 * legacy FXSAVE + XSAVE header + AVX + AVX-512 + PKRU) and moves it in and
 * out of its host "stub" processes with
 *     ptrace(PTRACE_GETREGSET / PTRACE_SETREGSET, pid, NT_X86_XSTATE, &iov)
 * with iov_len = 2696.  The host kernel's xstateregs_set() only accepts a
 * buffer of exactly the host's full user xstate size (11008 bytes on a CPU
 * with AMX, whose TILECFG/TILEDATA components follow PKRU); a shorter one
 * fails with EFAULT.  GETREGSET just truncates, so UML believes it has
 * xstate support and then panics on the first SETREGSET when init starts:
 *     userspace - ptrace set fp regs failed, errno = 14
 *     Kernel panic - not syncing: Attempted to kill init! exitcode=0x0000000b
 *
 * Fix: wrap ptrace().  For PTRACE_SETREGSET/NT_X86_XSTATE with a buffer
 * shorter than the host's size, build a full-size buffer: UML's bytes first,
 * then the tail (components UML does not know about).  The tail is
 *   - zero-filled when the XSAVE header (xstate_bv, at byte 512 of UML's own
 *     buffer) marks none of the tail's components as in use: the kernel then
 *     loads those components in their init state and ignores the bytes.  This
 *     is the normal case: the tail is AMX state, which a guest process can
 *     never enable (it needs arch_prctl(ARCH_REQ_XCOMP_PERM), which UML does
 *     not implement), so it is always in its init state;
 *   - otherwise (defensive) the tracee's current tail, read back with a
 *     full-size PTRACE_GETREGSET, so whatever is there is kept as it was.
 * Everything UML can represent (x87/SSE/AVX/AVX-512/PKRU) is therefore saved
 * and restored per guest task by UML itself, exactly as without the shim.
 * All other ptrace requests (and GETREGSET, which truncates by itself) are
 * passed to the real libc ptrace() unchanged.
 *
 * Environment:
 *   XSTATE_SHIM_MODE=fix     (default) as above
 *   XSTATE_SHIM_MODE=off     pass everything through (shim inert)
 *   XSTATE_SHIM_MODE=fpregs  make GETREGSET NT_X86_XSTATE fail with EIO, so
 *                            UML falls back to PTRACE_GETFPREGS/SETFPREGS
 *                            (x87/SSE only).  Diagnostic only: it loses the
 *                            AVX/AVX-512 state of guest threads (see README).
 *   XSTATE_SHIM_DEBUG=1      log sizes and counters to stderr.
 *
 * Build: gcc -O2 -Wall -shared -fPIC -o xstate_shim.so xstate_shim.c -ldl
 * Use:   LD_PRELOAD=/path/xstate_shim.so linux.uml ...
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <elf.h>
#include <errno.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ptrace.h>
#include <sys/types.h>
#include <sys/uio.h>
#include <unistd.h>
#include <cpuid.h>

#ifndef NT_X86_XSTATE
#define NT_X86_XSTATE 0x202
#endif

#define XSAVE_HDR_OFFSET 512
#define XSAVE_HDR_END    576
#define MAX_XSTATE       (64 * 1024)

typedef long (*ptrace_fn)(enum __ptrace_request, ...);

static ptrace_fn real_ptrace;
static enum { MODE_FIX, MODE_OFF, MODE_FPREGS } mode = MODE_FIX;
static int debug;
static size_t host_size;             /* kernel's full NT_X86_XSTATE size, 0 = unknown */
static uint64_t xcr0;
static uint32_t comp_off[64], comp_size[64];
static unsigned long n_fixed_zero, n_fixed_readback, n_fail;

/* Scratch buffers.  UML is uniprocessor and its kernel is not preemptible,
 * and nothing in its IRQ paths moves FP state, so these are never used
 * concurrently; a busy flag still guards against re-entry (then we fall back
 * to the plain call and let UML report the error). */
static unsigned char full_buf[MAX_XSTATE] __attribute__((aligned(64)));
static unsigned char tail_buf[MAX_XSTATE] __attribute__((aligned(64)));
static volatile int busy;
static pid_t main_pid;

static void logmsg(const char *fmt, ...)
{
	char line[256];
	va_list ap;
	int n;

	if (!debug)
		return;
	va_start(ap, fmt);
	n = vsnprintf(line, sizeof(line), fmt, ap);
	va_end(ap);
	if (n > 0) {
		if (n > (int)sizeof(line) - 1)
			n = sizeof(line) - 1;
		(void)!write(2, line, n);
	}
}

static uint64_t read_xcr0(void)
{
	unsigned a, b, c, d;
	uint32_t lo, hi;

	if (!__get_cpuid(1, &a, &b, &c, &d) || !(c & (1u << 27))) /* OSXSAVE */
		return 0;
	__asm__ volatile("xgetbv" : "=a"(lo), "=d"(hi) : "c"(0));
	return ((uint64_t)hi << 32) | lo;
}

__attribute__((constructor)) static void shim_init(void)
{
	const char *m = getenv("XSTATE_SHIM_MODE");
	const char *d = getenv("XSTATE_SHIM_DEBUG");
	unsigned a, b, c, dd;
	int i;

	real_ptrace = (ptrace_fn)dlsym(RTLD_NEXT, "ptrace");
	main_pid = getpid();
	debug = d && *d && strcmp(d, "0") != 0;
	if (m && !strcmp(m, "off"))
		mode = MODE_OFF;
	else if (m && !strcmp(m, "fpregs"))
		mode = MODE_FPREGS;
	xcr0 = read_xcr0();
	for (i = 2; i < 64; i++) {
		if (!(xcr0 & (1ull << i)))
			continue;
		__cpuid_count(0xd, i, a, b, c, dd);
		comp_size[i] = a;
		comp_off[i] = b;
	}
	logmsg("xstate_shim: loaded, mode=%s xcr0=%#llx\n",
	       mode == MODE_FIX ? "fix" : mode == MODE_OFF ? "off" : "fpregs",
	       (unsigned long long)xcr0);
}

__attribute__((destructor)) static void shim_fini(void)
{
	if (getpid() != main_pid)
		return;
	logmsg("xstate_shim: host_size=%zu fixed(zero-tail)=%lu fixed(readback)=%lu failed=%lu\n",
	       host_size, n_fixed_zero, n_fixed_readback, n_fail);
}

static long do_real(enum __ptrace_request req, pid_t pid, void *addr, void *data)
{
	if (!real_ptrace) {
		errno = ENOSYS;
		return -1;
	}
	return real_ptrace(req, pid, addr, data);
}

/* Highest end offset of the components marked in-use in xstate_bv. */
static size_t used_end(uint64_t xstate_bv)
{
	size_t end = XSAVE_HDR_END;
	int i;

	for (i = 2; i < 64; i++)
		if ((xstate_bv & (1ull << i)) && comp_size[i] &&
		    comp_off[i] + comp_size[i] > end)
			end = comp_off[i] + comp_size[i];
	return end;
}

static int probe_host_size(pid_t pid)
{
	struct iovec iov = { tail_buf, sizeof(tail_buf) };

	if (do_real(PTRACE_GETREGSET, pid, (void *)(uintptr_t)NT_X86_XSTATE, &iov) < 0)
		return -1;
	host_size = iov.iov_len;
	logmsg("xstate_shim: host NT_X86_XSTATE size=%zu\n", host_size);
	return 0;
}

static long fixed_setregset(pid_t pid, struct iovec *uiov)
{
	struct iovec iov;
	size_t len = uiov->iov_len;
	uint64_t bv = 0;
	long r;
	int saved_errno;

	if (host_size == 0 && probe_host_size(pid) < 0)
		return -2;
	if (len >= host_size || host_size > MAX_XSTATE || len < XSAVE_HDR_END)
		return -2;             /* nothing to fix / cannot: pass through */

	memcpy(full_buf, uiov->iov_base, len);
	memcpy(&bv, full_buf + XSAVE_HDR_OFFSET, sizeof(bv));
	if (used_end(bv) <= len) {
		/* Tail components are in init state: their bytes are ignored. */
		memset(full_buf + len, 0, host_size - len);
		n_fixed_zero++;
	} else {
		/* Tail state in use: keep the tracee's current tail. */
		struct iovec g = { tail_buf, host_size };

		if (do_real(PTRACE_GETREGSET, pid, (void *)(uintptr_t)NT_X86_XSTATE, &g) < 0 ||
		    g.iov_len != host_size)
			return -2;
		memcpy(full_buf + len, tail_buf + len, host_size - len);
		n_fixed_readback++;
	}
	iov.iov_base = full_buf;
	iov.iov_len = host_size;
	r = do_real(PTRACE_SETREGSET, pid, (void *)(uintptr_t)NT_X86_XSTATE, &iov);
	if (r < 0) {
		saved_errno = errno;
		n_fail++;
		logmsg("xstate_shim: full-size SETREGSET pid=%d failed errno=%d\n",
		       (int)pid, saved_errno);
		errno = saved_errno;
	}
	return r;
}

long ptrace(enum __ptrace_request req, ...)
{
	va_list ap;
	pid_t pid;
	void *addr, *data;
	long r;

	va_start(ap, req);
	pid = va_arg(ap, pid_t);
	addr = va_arg(ap, void *);
	data = va_arg(ap, void *);
	va_end(ap);

	if (mode == MODE_OFF || (uintptr_t)addr != NT_X86_XSTATE || !data)
		return do_real(req, pid, addr, data);

	if (mode == MODE_FPREGS && (int)req == PTRACE_GETREGSET) {
		errno = EIO;
		return -1;
	}
	if (mode == MODE_FIX && (int)req == PTRACE_SETREGSET && !busy) {
		busy = 1;
		r = fixed_setregset(pid, (struct iovec *)data);
		busy = 0;
		if (r != -2)
			return r;
	}
	return do_real(req, pid, addr, data);
}
