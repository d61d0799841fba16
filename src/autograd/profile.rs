//! Per-op time accounting, switched on with the environment variable `TCDEPTH_PROFILE=1`, or for
//! one closure on the current thread with [`record`].
//!
//! Every [`Tape::apply`](super::Tape::apply) (forward) and every op's backward in
//! [`Tape::backward`](super::Tape::backward) is timed under the key (op name, pass, input shapes),
//! so a user can see which layer of which network costs what: `tcdepth train` and the
//! `train_step` benchmark print the table at the end when the variable is set. Disabled (the
//! default), the cost is one relaxed atomic load per op.
//!
//! Times are wall-clock and include everything the op does (its parallel kernels, allocation of
//! its output or gradient buffers); engine-level work outside ops (zeroing gradient slots,
//! accumulating repeated inputs) is not attributed.
//!
//! [`record`] books into a table of its own thread, never the process-wide one, and switches
//! nothing for other threads: a test (or a caller) profiling one computation cannot see, clear or
//! be disturbed by ops that other threads run at the same time.

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::{Duration, Instant};

use crate::tensor::Tensor;

/// 0 = not read yet, 1 = off, 2 = on.
static STATE: AtomicU8 = AtomicU8::new(0);

type Key = (&'static str, Pass, String);

type Table = HashMap<Key, (u64, Duration)>;

static TABLE: Mutex<Option<Table>> = Mutex::new(None);

thread_local! {
    /// The table of a running [`record`] on this thread (`None` outside one).
    static LOCAL: RefCell<Option<Table>> = const { RefCell::new(None) };
}

/// Which half of an op a measurement belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Pass {
    /// The op's forward.
    Forward,
    /// The op's vector–Jacobian product.
    Backward,
}

/// True when `TCDEPTH_PROFILE` is set to anything but `0` or empty (read once at the first call).
pub fn enabled() -> bool {
    match STATE.load(Ordering::Relaxed) {
        1 => false,
        2 => true,
        _ => {
            let on = std::env::var("TCDEPTH_PROFILE").is_ok_and(|v| !v.is_empty() && v != "0");
            STATE.store(if on { 2 } else { 1 }, Ordering::Relaxed);
            on
        }
    }
}

fn recording_here() -> bool {
    LOCAL.with(|l| l.borrow().is_some())
}

/// Runs `f` with profiling on for the ops this thread applies and back-propagates, and returns
/// its result with what those ops cost, most expensive first. The process-wide table and switch
/// are untouched, so concurrent callers on other threads are neither recorded nor affected.
/// Nested calls book into the innermost one.
pub fn record<T>(f: impl FnOnce() -> T) -> (T, Vec<Row>) {
    let outer = LOCAL.with(|l| l.borrow_mut().replace(HashMap::new()));
    // Restores the outer table even if `f` unwinds.
    struct Restore(Option<Option<Table>>);
    impl Drop for Restore {
        fn drop(&mut self) {
            if let Some(outer) = self.0.take() {
                LOCAL.with(|l| *l.borrow_mut() = outer);
            }
        }
    }
    let mut restore = Restore(Some(outer));
    let out = f();
    let outer = restore.0.take().expect("restored once");
    let table = LOCAL.with(|l| std::mem::replace(&mut *l.borrow_mut(), outer));
    (out, rows_of(table.unwrap_or_default()))
}

/// A running measurement; [`Timer::finish`] books it.
pub struct Timer(Option<Instant>);

/// Starts timing an op if profiling is on.
pub fn start() -> Timer {
    Timer((recording_here() || enabled()).then(Instant::now))
}

impl Timer {
    /// Books the elapsed time under (`name`, `pass`, shapes of `inputs`).
    pub fn finish(self, name: &'static str, pass: Pass, inputs: &[&Tensor]) {
        let Some(t0) = self.0 else { return };
        let dt = t0.elapsed();
        let shapes = inputs
            .iter()
            .map(|t| format!("{:?}", t.shape()))
            .collect::<Vec<_>>()
            .join(" ");
        let book = |t: &mut Table| {
            let e = t.entry((name, pass, shapes)).or_insert((0, Duration::ZERO));
            e.0 += 1;
            e.1 += dt;
        };
        LOCAL.with(|l| match l.borrow_mut().as_mut() {
            Some(local) => book(local),
            None => {
                let mut table = TABLE.lock().unwrap_or_else(|e| e.into_inner());
                book(table.get_or_insert_with(HashMap::new))
            }
        });
    }
}

/// One row of the report.
#[derive(Clone, Debug)]
pub struct Row {
    /// Op name.
    pub name: &'static str,
    /// Forward or backward.
    pub pass: Pass,
    /// Input shapes, space-separated.
    pub shapes: String,
    /// Number of calls.
    pub calls: u64,
    /// Total time.
    pub total: Duration,
}

/// Everything booked so far, most expensive first, and clears the table.
pub fn take() -> Vec<Row> {
    let table = TABLE.lock().unwrap_or_else(|e| e.into_inner()).take();
    rows_of(table.unwrap_or_default())
}

fn rows_of(table: Table) -> Vec<Row> {
    let mut rows: Vec<Row> = table
        .into_iter()
        .map(|((name, pass, shapes), (calls, total))| Row {
            name,
            pass,
            shapes,
            calls,
            total,
        })
        .collect();
    rows.sort_by(|a, b| b.total.cmp(&a.total).then_with(|| a.name.cmp(b.name)));
    rows
}

/// A text report of [`take`]: totals per op name and pass, then the `top` most expensive
/// (op, pass, shapes) rows.
pub fn report(top: usize) -> String {
    use std::fmt::Write;
    let rows = take();
    let all: Duration = rows.iter().map(|r| r.total).sum();
    let pct = |d: Duration| 100.0 * d.as_secs_f64() / all.as_secs_f64().max(1e-12);
    let mut by_op: HashMap<(&'static str, Pass), (u64, Duration)> = HashMap::new();
    for r in &rows {
        let e = by_op.entry((r.name, r.pass)).or_default();
        e.0 += r.calls;
        e.1 += r.total;
    }
    let mut ops: Vec<_> = by_op.into_iter().collect();
    ops.sort_by_key(|o| std::cmp::Reverse(o.1.1));
    let mut s = String::new();
    let _ = writeln!(s, "op profile: {:.3} s in ops", all.as_secs_f64());
    let _ = writeln!(s, "{:>9} {:>6} {:>8}  op", "seconds", "%", "calls");
    for ((name, pass), (calls, total)) in &ops {
        let _ = writeln!(
            s,
            "{:>9.3} {:>5.1}% {:>8}  {name} {pass:?}",
            total.as_secs_f64(),
            pct(*total),
            calls
        );
    }
    let _ = writeln!(s, "top {top} by shape:");
    for r in rows.iter().take(top) {
        let _ = writeln!(
            s,
            "{:>9.3} {:>5.1}% {:>8}  {} {:?} {}",
            r.total.as_secs_f64(),
            pct(r.total),
            r.calls,
            r.name,
            r.pass,
            r.shapes
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::autograd::Tape;

    #[test]
    fn records_forward_and_backward_of_each_op_by_shape() {
        let ((), rows) = record(|| {
            let tape = Tape::new();
            let x = tape.leaf(Tensor::from_vec(&[5], vec![1.0, -2.0, 3.0, 0.5, -0.25]));
            let y = x.relu().sum();
            let _ = tape.backward(y);
        });
        let relu: Vec<_> = rows.iter().filter(|r| r.name == "relu").collect();
        assert_eq!(relu.len(), 2, "{rows:?}");
        assert!(relu.iter().all(|r| r.calls == 1 && r.shapes == "[5]"));
        assert!(relu.iter().any(|r| r.pass == Pass::Backward));
    }

    /// Ops on another thread at the same time are not booked, and nested calls stay separate.
    #[test]
    fn record_sees_only_its_own_thread() {
        let ((inner, other), outer) = record(|| {
            let other = std::thread::spawn(|| {
                let tape = Tape::new();
                let x = tape.leaf(Tensor::from_vec(&[3], vec![1.0, 2.0, 3.0]));
                let _ = tape.backward(x.relu().sum());
            });
            let ((), inner) = record(|| {
                let tape = Tape::new();
                let _ = tape.leaf(Tensor::from_vec(&[2], vec![1.0, 2.0])).relu();
            });
            let tape = Tape::new();
            let _ = tape.leaf(Tensor::from_vec(&[4], vec![1.0; 4])).sum();
            (inner, other.join())
        });
        assert!(other.is_ok());
        assert_eq!(inner.len(), 1, "{inner:?}");
        assert_eq!((inner[0].name, inner[0].shapes.as_str()), ("relu", "[2]"));
        assert!(outer.iter().all(|r| r.shapes == "[4]"), "{outer:?}");
    }
}
