#![allow(unsafe_code)] // a counting global allocator
//! `step` and `cost` of the driving envs allocate nothing once reset (the Env contract).
//! A counting global allocator counts this thread's allocations only.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use hardline_envs::{EnvOutput, Registry};
use serde_json::json;

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCS.with(|c| c.get())
}

#[test]
fn driving_step_and_cost_do_not_allocate() {
    let reg = Registry::builtin();
    for (id, cfg, action) in [
        ("highway-v0", json!({}), vec![3.0f32]),
        ("highway-fast-v0", json!({}), vec![1.0]),
        (
            "highway-v0",
            json!({"action": {"type": "ContinuousAction"}, "observation": {"type": "Kinematics", "order": "shuffled"}}),
            vec![0.2, 0.01],
        ),
    ] {
        let mut env = reg.make(id, &cfg).unwrap();
        let s = env.spec().clone();
        let (mut obs, mut costs, mut info) = (
            vec![0.0; s.obs_dim()],
            vec![0.0; s.num_costs()],
            vec![0.0; s.num_info()],
        );
        env.reset(
            Some(1),
            EnvOutput {
                obs: &mut obs,
                costs: &mut costs,
                info: &mut info,
            },
        )
        .unwrap();
        // Warm up once (a first cost() may size its scratch world).
        env.cost(&action, &mut costs, &mut info).unwrap();
        let before = allocations();
        for _ in 0..5 {
            env.cost(&action, &mut costs, &mut info).unwrap();
            let r = env
                .step(
                    &action,
                    EnvOutput {
                        obs: &mut obs,
                        costs: &mut costs,
                        info: &mut info,
                    },
                )
                .unwrap();
            if r.done() {
                break;
            }
        }
        assert_eq!(allocations() - before, 0, "{id} {cfg}: step/cost allocated");
    }
}
