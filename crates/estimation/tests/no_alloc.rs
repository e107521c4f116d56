//! A tick allocates nothing after warm-up (counting global allocator in this test binary).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use kairos_estimation::math::V3;
use kairos_estimation::synth::{CartesianLegs, SensorNoise, Synth, SynthConfig};
use kairos_estimation::{A1Legs, Estimator, EstimatorSettings, LowStateSample};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn ticks_do_not_allocate() {
    // Gait with contact switches, NaN samples and the calibration → running transition.
    let cfg = SynthConfig {
        gait: true,
        forward_speed: 0.3,
        noise: SensorNoise::nominal(V3::new(0.01, 0.0, 0.0), V3::ZERO),
        ..Default::default()
    };
    let mut synth = Synth::new(cfg);
    let samples: Vec<LowStateSample> = (0..4000)
        .map(|k| {
            let mut s = synth.next_sample().0;
            if k % 97 == 0 {
                s.gyro[1] = f64::NAN;
                s.q[4] = f64::NAN;
            }
            s
        })
        .collect();
    let mut est = Estimator::new(EstimatorSettings::default(), CartesianLegs).unwrap();
    est.step(&samples[0], None);
    let before = ALLOCS.load(Ordering::Relaxed);
    for s in &samples[1..] {
        est.step(s, None);
    }
    assert_eq!(ALLOCS.load(Ordering::Relaxed) - before, 0);

    let mut est = Estimator::new(EstimatorSettings::default(), A1Legs::default()).unwrap();
    let s = LowStateSample {
        accel: [0.0, 0.0, 9.81],
        q: [
            0.0, 0.9, -1.8, 0.0, 0.9, -1.8, 0.0, 0.9, -1.8, 0.0, 0.9, -1.8,
        ],
        ..Default::default()
    };
    est.step(&s, None);
    let before = ALLOCS.load(Ordering::Relaxed);
    for k in 0..2000 {
        let s = LowStateSample {
            stamp: k as f64 * 1e-3,
            ..s
        };
        est.step(&s, None);
    }
    assert_eq!(ALLOCS.load(Ordering::Relaxed) - before, 0);
}
