//! The control path allocates nothing after warm-up: receive none, publish only iceoryx2's
//! own per-loan bookkeeping (1 small allocation per sample in iceoryx2 0.10).

use kairos_ipc::*;
use kairos_testing::{CountingAlloc, count_allocations};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[test]
fn publish_and_receive_do_not_allocate() {
    let s = IpcSettings::unique_for_test("alloc");
    let bus = Bus::new("alloc", &s).unwrap();
    let mut sub = bus.subscriber::<LowState>().unwrap();
    let mut publ = bus.publisher::<LowState>().unwrap();
    let mut cmd_sub = bus.subscriber::<JointCommand>().unwrap();
    let mut cmd_pub = bus.publisher::<JointCommand>().unwrap();
    let mut m = LowState::default();
    let c = JointCommand::default();
    for k in 0..100 {
        m.tick = k;
        publ.publish(&m, k as u64).unwrap();
        sub.receive_newest().unwrap().unwrap();
        cmd_pub.publish(&c, k as u64).unwrap();
        cmd_sub.receive().unwrap().unwrap();
    }
    let (mut a_pub, mut a_recv) = (0, 0);
    let mut got = 0u32;
    for k in 100..1100 {
        m.tick = k;
        a_pub += count_allocations(|| {
            publ.publish(&m, k as u64).unwrap();
            cmd_pub.publish(&c, k as u64).unwrap();
        });
        a_recv += count_allocations(|| {
            got += sub
                .receive_newest()
                .unwrap()
                .map_or(0, |r| (r.tick == k) as u32);
            got += cmd_sub.receive().unwrap().is_some() as u32;
            assert!(sub.receive().unwrap().is_none());
        });
    }
    assert_eq!(got, 2000);
    assert_eq!(a_recv, 0, "receive allocated");
    // iceoryx2 0.10 `loan_uninit` allocates one 48-byte Rc per sample
    // (`ChunkMutInnerSharedState`, sample_mut_uninit.rs); nothing else on the publish path may.
    assert!(
        a_pub <= 2000,
        "publish allocated {a_pub} times for 2000 samples"
    );
    drop((sub, publ, cmd_sub, cmd_pub, bus));
    remove_prefix_leftovers(&s);
}
