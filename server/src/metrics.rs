//! Counters for `GET /metrics`, in the Prometheus text format.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::time::Duration;

/// Upper bounds of the latency histogram buckets, seconds.
const BUCKETS: [f64; 12] = [
    25e-6, 50e-6, 100e-6, 250e-6, 500e-6, 1e-3, 2.5e-3, 5e-3, 10e-3, 25e-3, 100e-3, 1.0,
];

#[derive(Default)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

#[derive(Default)]
struct Inner {
    live_instances: usize,
    live_handles: usize,
    in_flight: usize,
    env_work: usize,
    steps: BTreeMap<String, u64>,
    requests: BTreeMap<(&'static str, &'static str), u64>,
    latency: BTreeMap<&'static str, Histogram>,
}

#[derive(Default)]
pub struct Metrics {
    inner: Mutex<Inner>,
}

impl Metrics {
    pub fn observe_call(&self, call: &'static str, code: &'static str, elapsed: Duration) {
        let mut m = self.inner.lock().expect("metrics lock");
        *m.requests.entry((call, code)).or_default() += 1;
        let h = m.latency.entry(call).or_default();
        let secs = elapsed.as_secs_f64();
        for (bucket, bound) in h.counts.iter_mut().zip(BUCKETS) {
            if secs <= bound {
                *bucket += 1;
            }
        }
        h.count += 1;
        h.sum += secs;
    }

    pub fn add_steps(&self, env_id: &str, n: u64) {
        let mut m = self.inner.lock().expect("metrics lock");
        match m.steps.get_mut(env_id) {
            Some(v) => *v += n,
            None => {
                m.steps.insert(env_id.to_string(), n);
            }
        }
    }

    pub fn set_live(&self, instances: usize, handles: usize) {
        let mut m = self.inner.lock().expect("metrics lock");
        m.live_instances = instances;
        m.live_handles = handles;
    }

    /// Calls being dispatched, and env work running on the blocking pool (also work whose call
    /// already answered DEADLINE_EXCEEDED).
    pub fn set_in_flight(&self, calls: usize, env_work: usize) {
        let mut m = self.inner.lock().expect("metrics lock");
        m.in_flight = calls;
        m.env_work = env_work;
    }

    pub fn render(&self) -> String {
        let m = self.inner.lock().expect("metrics lock");
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# HELP hardline_calls_in_flight Calls being dispatched now (this scrape excluded).\n# TYPE hardline_calls_in_flight gauge\nhardline_calls_in_flight {}",
            m.in_flight
        );
        let _ = writeln!(
            out,
            "# HELP hardline_env_work_running Env work on the blocking pool, including work past its call's deadline.\n# TYPE hardline_env_work_running gauge\nhardline_env_work_running {}",
            m.env_work
        );
        let _ = writeln!(
            out,
            "# HELP hardline_live_instances Env instances alive across all handles."
        );
        let _ = writeln!(
            out,
            "# TYPE hardline_live_instances gauge\nhardline_live_instances {}",
            m.live_instances
        );
        let _ = writeln!(out, "# HELP hardline_live_handles Open handles.");
        let _ = writeln!(
            out,
            "# TYPE hardline_live_handles gauge\nhardline_live_handles {}",
            m.live_handles
        );
        let _ = writeln!(
            out,
            "# HELP hardline_env_steps_total Instance steps taken, by env id."
        );
        let _ = writeln!(out, "# TYPE hardline_env_steps_total counter");
        for (env, n) in &m.steps {
            let _ = writeln!(out, "hardline_env_steps_total{{env_id=\"{env}\"}} {n}");
        }
        let _ = writeln!(
            out,
            "# HELP hardline_requests_total Calls by name and status code, both transports."
        );
        let _ = writeln!(out, "# TYPE hardline_requests_total counter");
        for ((call, code), n) in &m.requests {
            let _ = writeln!(
                out,
                "hardline_requests_total{{call=\"{call}\",code=\"{code}\"}} {n}"
            );
        }
        let _ = writeln!(
            out,
            "# HELP hardline_request_duration_seconds Time inside the server per call."
        );
        let _ = writeln!(out, "# TYPE hardline_request_duration_seconds histogram");
        for (call, h) in &m.latency {
            for (count, bound) in h.counts.iter().zip(BUCKETS) {
                let _ = writeln!(out, "hardline_request_duration_seconds_bucket{{call=\"{call}\",le=\"{bound}\"}} {count}");
            }
            let _ = writeln!(
                out,
                "hardline_request_duration_seconds_bucket{{call=\"{call}\",le=\"+Inf\"}} {}",
                h.count
            );
            let _ = writeln!(
                out,
                "hardline_request_duration_seconds_sum{{call=\"{call}\"}} {}",
                h.sum
            );
            let _ = writeln!(
                out,
                "hardline_request_duration_seconds_count{{call=\"{call}\"}} {}",
                h.count
            );
        }
        out
    }
}
