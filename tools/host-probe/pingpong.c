// Round trip of a cache line between the two vCPUs, and bandwidth of reading data the other vCPU wrote.
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+1e-9*t.tv_nsec;}
static _Atomic long flag __attribute__((aligned(64)));
static void pin(int c){cpu_set_t s;CPU_ZERO(&s);CPU_SET(c,&s);sched_setaffinity(0,sizeof s,&s);}
#define R 200000
#define MB (1<<20)
static double *buf; static _Atomic int phase;
static void* other(void*p){ pin(1);
  for(long i=0;i<R;i++){ while(atomic_load_explicit(&flag,memory_order_acquire)!=2*i+1); atomic_store_explicit(&flag,2*i+2,memory_order_release);}
  // write 1 MB then hand over, 50 times
  for(int k=0;k<50;k++){ while(atomic_load(&phase)!=2*k+1); for(int j=0;j<MB/8;j++) buf[j]=k+j; atomic_store(&phase,2*k+2);} return 0;}
int main(){ pthread_t t; buf=malloc(MB); memset(buf,0,MB); pin(0); pthread_create(&t,0,other,0);
  double t0=now(); for(long i=0;i<R;i++){ atomic_store_explicit(&flag,2*i+1,memory_order_release); while(atomic_load_explicit(&flag,memory_order_acquire)!=2*i+2);} double rt=(now()-t0)/R;
  double rd=0, s=0; for(int k=0;k<50;k++){ atomic_store(&phase,2*k+1); while(atomic_load(&phase)!=2*k+2); double a=now(); for(int j=0;j<MB/8;j++) s+=buf[j]; rd+=now()-a; }
  pthread_join(t,0); printf("round trip %.0f ns, read of 1 MB the other vCPU wrote %.1f us (%.1f GB/s) %g\n", rt*1e9, rd/50*1e6, MB/(rd/50)/1e9, s>0?0.0:1.0); }
