/*
 * simdregs.c - check that SIMD register state survives context switches.
 *
 * Usage: simdregs NTHREADS SECONDS
 *
 * Each thread repeatedly fills every vector register (zmm0-31 and the opmask
 * registers k0-7 when built with -mavx512f -mavx512bw, else ymm0-15) with a
 * pattern unique to the thread and round, then makes syscalls
 * (sched_yield/getppid) and spins so that the kernel switches to the other
 * threads -- which load their own patterns into the same registers -- and
 * then stores all registers and compares.  Any lost or leaked state (e.g. a
 * kernel that only saves the SSE part) shows up as a mismatch.
 *
 * Used by `scripts/uml-run --self-test` inside user-mode Linux, where the
 * threads of one process share one host process and UML itself must save and
 * restore each thread's state through ptrace.  Exit status 0 = no mismatch.
 */
#define _GNU_SOURCE
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#if defined(__AVX512F__) && defined(__AVX512BW__)
#define NVEC 32
#define VQW 8 /* qwords per register */
#define NK 8
#define KIND "zmm0-31 + k0-7"
#else
#define NVEC 16
#define VQW 4
#define NK 0
#define KIND "ymm0-15"
#endif

struct dump {
	uint64_t v[NVEC][VQW];
	uint64_t k[NK ? NK : 1];
} __attribute__((aligned(64)));

static double seconds;
static volatile long total_rounds, total_errors;
static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;

#if NVEC == 32
#define SETV(n) "vpbroadcastq %%rax, %%zmm" #n "\n\tinc %%rax\n\t"
#define STV(n) "vmovdqu64 %%zmm" #n ", " #n "*64(%%rdi)\n\t"
#define SETK(n) "kmovq %%rax, %%k" #n "\n\tinc %%rax\n\t"
#define STK(n) "kmovq %%k" #n ", 2048+" #n "*8(%%rdi)\n\t"
#define CLOBBER_V                                                            \
	"xmm0", "xmm1", "xmm2", "xmm3", "xmm4", "xmm5", "xmm6", "xmm7", "xmm8",  \
	"xmm9", "xmm10", "xmm11", "xmm12", "xmm13", "xmm14", "xmm15", "xmm16",   \
	"xmm17", "xmm18", "xmm19", "xmm20", "xmm21", "xmm22", "xmm23", "xmm24",  \
	"xmm25", "xmm26", "xmm27", "xmm28", "xmm29", "xmm30", "xmm31", "k0",     \
	"k1", "k2", "k3", "k4", "k5", "k6", "k7"
#else
#define SETV(n) "vmovq %%rax, %%xmm" #n "\n\tvpbroadcastq %%xmm" #n ", %%ymm" #n "\n\tinc %%rax\n\t"
#define STV(n) "vmovdqu %%ymm" #n ", " #n "*32(%%rdi)\n\t"
#define CLOBBER_V                                                           \
	"xmm0", "xmm1", "xmm2", "xmm3", "xmm4", "xmm5", "xmm6", "xmm7", "xmm8", \
	"xmm9", "xmm10", "xmm11", "xmm12", "xmm13", "xmm14", "xmm15"
#endif

static void one_round(uint64_t base, long syscalls, long spin, struct dump *d)
{
	__asm__ volatile(
		"mov %[base], %%rax\n\t"
		SETV(0) SETV(1) SETV(2) SETV(3) SETV(4) SETV(5) SETV(6) SETV(7)
		SETV(8) SETV(9) SETV(10) SETV(11) SETV(12) SETV(13) SETV(14) SETV(15)
#if NVEC == 32
		SETV(16) SETV(17) SETV(18) SETV(19) SETV(20) SETV(21) SETV(22) SETV(23)
		SETV(24) SETV(25) SETV(26) SETV(27) SETV(28) SETV(29) SETV(30) SETV(31)
		SETK(0) SETK(1) SETK(2) SETK(3) SETK(4) SETK(5) SETK(6) SETK(7)
#endif
		"mov %[n], %%r12\n\t"
		"1:\n\t"
		"mov $24, %%eax\n\t" /* sched_yield */
		"syscall\n\t"
		"mov $110, %%eax\n\t" /* getppid */
		"syscall\n\t"
		"mov %[spin], %%r13\n\t"
		"2: pause\n\t"
		"dec %%r13\n\t"
		"jnz 2b\n\t"
		"dec %%r12\n\t"
		"jnz 1b\n\t"
		"mov %[d], %%rdi\n\t"
		STV(0) STV(1) STV(2) STV(3) STV(4) STV(5) STV(6) STV(7)
		STV(8) STV(9) STV(10) STV(11) STV(12) STV(13) STV(14) STV(15)
#if NVEC == 32
		STV(16) STV(17) STV(18) STV(19) STV(20) STV(21) STV(22) STV(23)
		STV(24) STV(25) STV(26) STV(27) STV(28) STV(29) STV(30) STV(31)
		STK(0) STK(1) STK(2) STK(3) STK(4) STK(5) STK(6) STK(7)
#endif
		"vzeroupper\n\t"
		:
		: [base] "r"(base), [n] "r"(syscalls), [spin] "r"(spin), [d] "r"(d)
		: "rax", "rcx", "rdx", "rdi", "rsi", "r11", "r12", "r13", "memory", "cc",
		  CLOBBER_V);
}

static double now(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void *worker(void *arg)
{
	long id = (long)arg, rounds = 0, errors = 0;
	double end = now() + seconds;
	struct dump *d = aligned_alloc(64, sizeof(*d));
	int r, q;

	while (now() < end) {
		uint64_t base = ((uint64_t)(id + 1) << 48) | ((uint64_t)rounds << 16);

		memset(d, 0, sizeof(*d));
		one_round(base, 20, 2000, d);
		for (r = 0; r < NVEC; r++)
			for (q = 0; q < VQW; q++)
				if (d->v[r][q] != base + r) {
					if (errors < 3)
						fprintf(stderr, "thread %ld round %ld: vec%d[%d]=%#llx expected %#llx\n",
							id, rounds, r, q, (unsigned long long)d->v[r][q],
							(unsigned long long)(base + r));
					errors++;
				}
		for (r = 0; r < NK; r++)
			if (d->k[r] != base + NVEC + r) {
				if (errors < 3)
					fprintf(stderr, "thread %ld round %ld: k%d=%#llx expected %#llx\n", id,
						rounds, r, (unsigned long long)d->k[r],
						(unsigned long long)(base + NVEC + r));
				errors++;
			}
		rounds++;
	}
	free(d);
	pthread_mutex_lock(&mu);
	total_rounds += rounds;
	total_errors += errors;
	pthread_mutex_unlock(&mu);
	return NULL;
}

int main(int argc, char **argv)
{
	int n = argc > 1 ? atoi(argv[1]) : 4, i;
	pthread_t th[64];

	seconds = argc > 2 ? atof(argv[2]) : 1.0;
	if (n < 1 || n > 64)
		n = 4;
	for (i = 0; i < n; i++)
		pthread_create(&th[i], NULL, worker, (void *)(long)i);
	for (i = 0; i < n; i++)
		pthread_join(th[i], NULL);
	printf("simdregs: %s, %d threads, %ld rounds, %ld mismatching registers\n", KIND, n,
	       total_rounds, total_errors);
	return total_errors ? 1 : (total_rounds ? 0 : 2);
}
