// Per-thread FMA throughput alone vs with a second thread on the other vCPU.
#define _GNU_SOURCE
#include <immintrin.h>
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <time.h>
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+1e-9*t.tv_nsec;}
static volatile double sink;
__attribute__((target("avx2,fma"))) static double work(long n){
  __m256d a0=_mm256_set1_pd(1.0),a1=a0,a2=a0,a3=a0,a4=a0,a5=a0,a6=a0,a7=a0,a8=a0,a9=a0;
  __m256d m=_mm256_set1_pd(0.9999999), c=_mm256_set1_pd(1e-7);
  for(long k=0;k<n;k++){ 
#define F(x) x=_mm256_fmadd_pd(x,m,c);
  F(a0)F(a1)F(a2)F(a3)F(a4)F(a5)F(a6)F(a7)F(a8)F(a9) __asm__ volatile("" : "+x"(a0),"+x"(a1),"+x"(a2),"+x"(a3),"+x"(a4),"+x"(a5),"+x"(a6),"+x"(a7),"+x"(a8),"+x"(a9)); }
  __m256d s=_mm256_add_pd(_mm256_add_pd(_mm256_add_pd(a0,a1),_mm256_add_pd(a2,a3)),_mm256_add_pd(_mm256_add_pd(a4,a5),_mm256_add_pd(_mm256_add_pd(a6,a7),_mm256_add_pd(a8,a9)))); double o[4]; _mm256_storeu_pd(o,s); return o[0];
}
static long N=200000000;
static void* run(void* p){ int cpu=*(int*)p; cpu_set_t s; CPU_ZERO(&s); CPU_SET(cpu,&s); sched_setaffinity(0,sizeof s,&s);
  double t=now(); sink=work(N); double dt=now()-t; printf("cpu %d: %.2f GFMA-lanes/s\n",cpu, N*10*4/dt/1e9); return 0;}
int main(){ int c0=0,c1=1; pthread_t a,b;
  printf("alone:\n"); run(&c0); run(&c1);
  printf("together:\n"); pthread_create(&a,0,run,&c0); pthread_create(&b,0,run,&c1); pthread_join(a,0); pthread_join(b,0); }
