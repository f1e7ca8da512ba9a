//! The control steps allocate nothing: a counting global allocator watches them.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use controllers::{
    ControllerKind, Estimate, Gains, HighLevel, LowLevelKind, MuscleController, MuscleInput,
    MuscleReference, Observer, ObserverInput,
};
use muscle_model::MuscleModel;
use robot_description::{MAX_MUSCLES, Robot};
use trajectory::Trajectory;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call unchanged to the system allocator; only counts allocations.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: the caller's contract for `alloc` is passed on as is.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: as for `alloc` and `dealloc`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn root(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

/// One test only (the counter is global), covering the observer, a muscle and the high level.
#[test]
fn control_steps_do_not_allocate() {
    let robot = Robot::from_file(root("deploy/robots/anthrob.toml")).unwrap();
    let gains = Gains::from_file(root("deploy/gains/paper.toml")).unwrap();
    let model = MuscleModel::load(root("deploy/models/anthrob.json")).unwrap();
    let traj = Trajectory::from_file(root("deploy/trajectories/paper.toml")).unwrap();
    let m = robot.muscle_count();
    let mut learning_gains = gains;
    learning_gains.online_learning = Some(muscle_model::online::OnlineSettings::default());
    let mut learning = HighLevel::new(
        ControllerKind::AdJfmf,
        &robot,
        model.clone(),
        &learning_gains,
    )
    .unwrap();
    let mut high = HighLevel::new(ControllerKind::AdJfmf, &robot, model, &gains).unwrap();
    let mut low = MuscleController::new(LowLevelKind::Dsc, &robot, 0, &gains);
    let mut observer = Observer::new(&gains.observer, true);
    let mut out = [MuscleReference::default(); MAX_MUSCLES];
    // warm up (first solves may size internal buffers)
    for k in 0..10 {
        let r = traj.sample(f64::from(k) * 0.5);
        let est = Estimate {
            alpha: r.alpha,
            q_dot: r.q_dot,
            valid: true,
            frame_age_s: 0.0,
        };
        high.step(&est, &r, 5e-3, &mut out[..m]);
        learning.step(&est, &r, 5e-3, &mut out[..m]);
    }
    let mut high_allocations = 0;
    let mut learning_allocations = 0;
    let mut steps_learnt = 0;
    let mut fast_allocations = 0;
    for k in 0..200 {
        let t = f64::from(k) * 0.07;
        let r = traj.sample(t);
        let a = ALLOCATIONS.load(Ordering::Relaxed);
        let est = *observer.step(
            &ObserverInput {
                mocap: Some((r.alpha.shoulder, t)),
                elbow_rad: Some(r.alpha.elbow_rad),
                gamma0: r.q_ddot,
            },
            t,
            1e-3,
        );
        low.step(
            &MuscleInput {
                force_n: 10.0,
                spindle_velocity_rad_s: 0.1,
            },
            &out[0],
            1e-3,
        );
        let b = ALLOCATIONS.load(Ordering::Relaxed);
        high.step(&est, &r, 5e-3, &mut out[..m]);
        let c = ALLOCATIONS.load(Ordering::Relaxed);
        // a sample of the lengths (the model's own, 1 mm off), learnt from, then a step
        let mut lengths = [0.0; MAX_MUSCLES];
        learning
            .learner()
            .expect("learning")
            .model()
            .lengths(&r.alpha, &mut lengths[..m]);
        lengths[3] += 1e-3;
        let d = ALLOCATIONS.load(Ordering::Relaxed);
        let learnt = learning.learn_lengths(&r.alpha, &lengths[..m]);
        learning.step(&est, &r, 5e-3, &mut out[..m]);
        let e = ALLOCATIONS.load(Ordering::Relaxed);
        steps_learnt += usize::from(matches!(
            learnt,
            Some(muscle_model::online::Learned::Step { .. })
        ));
        fast_allocations += b - a;
        high_allocations += c - b;
        learning_allocations += e - d;
    }
    assert!(steps_learnt > 50, "{steps_learnt} samples learnt from");
    assert!(high.learner().is_none(), "no learning without the section");
    assert_eq!(
        learning_allocations, 0,
        "{learning_allocations} allocations in 200 samples learnt and high-level steps"
    );
    // the 1 kHz path: nothing at all
    assert_eq!(
        fast_allocations, 0,
        "observer and muscle steps allocated {fast_allocations} times"
    );
    // the 200 Hz high level: nothing either (the force distribution's dual Newton method works
    // on the stack; only its interior-point fallback, not taken here, allocates for its timer)
    assert_eq!(
        high_allocations, 0,
        "{high_allocations} allocations in 200 high-level steps"
    );
}
