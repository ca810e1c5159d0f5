//! The kinematics the control cycle calls allocate nothing: FK, the Jacobians, the arm angle,
//! the closed-form and the refined IK, also when they fail.
//!
//! A counting global allocator (this test binary's alone) counts allocations made on the
//! measuring thread while the flag is up.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use selfcal::model::{
    ArmConfig, IIWA7_PAPER_TABLE6, JOINTS, JointVector, MdhChain, Pose, RobotModel,
};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static MEASURING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if MEASURING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn count_allocations(work: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    MEASURING.with(|m| m.set(true));
    work();
    MEASURING.with(|m| m.set(false));
    ALLOCATIONS.load(Ordering::Relaxed) - before
}

#[test]
fn kinematics_allocate_nothing() {
    // The counter sees an allocation when there is one.
    assert_eq!(
        count_allocations(|| drop(std::hint::black_box(vec![1u8; 4]))),
        1
    );

    let nominal = RobotModel::iiwa7_nominal();
    let truth = nominal.with_chain(MdhChain::new(IIWA7_PAPER_TABLE6));
    let limits = nominal.limits.position;
    // Joint vectors on a deterministic lattice inside the limits, built before measuring.
    let joints: Vec<JointVector> = (0..2000)
        .map(|n| {
            JointVector::from_fn(|i, _| {
                limits[i % JOINTS] * (((n * (2 * i + 3)) % 199) as f64 / 99.0 - 1.0)
            })
        })
        .collect();
    let far = Pose::translation(5000.0, 0.0, 0.0);
    let mut checksum = 0.0;
    let mut solved = 0usize;
    let allocations = count_allocations(|| {
        for q in &joints {
            checksum += truth.tcp(q).translation.x + nominal.chain.flange(q).translation.y;
            checksum += truth.joint_jacobian(q)[(0, 0)] + truth.parameter_jacobian(q)[(1, 5)];
            if let Ok((psi, config)) = truth.arm_angle(q) {
                let tcp = truth.tcp(q);
                if let Ok(solution) = truth.inverse(&tcp, psi, config) {
                    solved += 1;
                    checksum += solution[0];
                }
                if let Ok(solutions) = nominal.arm.solve_all(&nominal.chain.flange(q), psi) {
                    checksum += solutions.len() as f64;
                }
                if let Ok(intervals) = nominal
                    .arm
                    .arm_angle_intervals(&nominal.chain.flange(q), config)
                {
                    checksum += intervals.measure();
                }
            }
            // Failures are values too, and building them allocates nothing.
            checksum += truth.inverse(&far, 0.0, ArmConfig::ALL[0]).is_err() as u8 as f64;
        }
    });
    assert!(checksum.is_finite());
    assert!(solved > 1000, "only {solved} solved: the lattice is off");
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in the kinematics"
    );
}
