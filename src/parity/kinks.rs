//! Replaying the reference's branch decisions at kinks (issue: parity at ReLU kinks and max-pool
//! ties).
//!
//! A ReLU input or a max-pool top-two gap within rounding of zero may be decided one way by the
//! reference and the other way here; the forward outputs agree to rounding, but the gradient that
//! flows through such an element is passed on one side and blocked on the other, and in a
//! BatchNorm network that shifts whole-layer gradients by percents. A case's `kinks` file lists,
//! per ReLU call and per max-pool call in execution order, every element inside a band around the
//! kink (a fraction of the rms of the op's input, far wider than the rounding difference between
//! implementations) with the reference's float32 decision. [`KinkReplay::install`] nudges those
//! elements of the op's input by a rounding-sized amount so that this implementation takes the
//! same branch; everything outside the band is compared as strictly as any other case.

use std::cell::RefCell;
use std::path::Path;
use std::rc::Rc;

use serde_json::Value;

use crate::autograd::Tape;
use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// The decisions to replay for one case.
#[derive(Debug, Clone)]
pub struct KinkReplay {
    /// Band half-width relative to the rms of the op's input.
    pub tolerance: f64,
    /// Per ReLU call: (flat input index, reference passed the gradient).
    pub relu: Vec<Vec<(usize, bool)>>,
    /// Per max-pool call: (flat output index, flat input index the reference picked).
    pub pool: Vec<Vec<(usize, usize)>>,
    /// Max-pool kernel, stride and padding.
    pub pool_geometry: (usize, usize, usize),
}

/// What the replay saw.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct KinkStats {
    /// ReLU calls made by the model.
    pub relu_calls: usize,
    /// Listed ReLU elements.
    pub relu_listed: usize,
    /// Listed ReLU elements this implementation decided the other way before the replay.
    pub relu_flipped: usize,
    /// Max-pool calls made by the model.
    pub pool_calls: usize,
    /// Listed max-pool windows.
    pub pool_listed: usize,
    /// Listed windows whose first maximum here was another element before the replay.
    pub pool_flipped: usize,
    /// ReLU inputs here within a tenth of the band of zero that the reference did not list:
    /// a disagreement far beyond rounding (the comparison then fails, or says why it passed).
    pub relu_unlisted: usize,
}

impl KinkStats {
    /// One line for the parity output.
    pub fn summary(&self) -> String {
        format!(
            "kinks replayed: {} ReLU inputs in {} calls ({} decided otherwise here), {} max-pool near-ties in {} calls ({} otherwise), {} unlisted near-zero inputs",
            self.relu_listed,
            self.relu_calls,
            self.relu_flipped,
            self.pool_listed,
            self.pool_calls,
            self.pool_flipped,
            self.relu_unlisted
        )
    }
}

fn bad(path: &Path, what: &str) -> Error {
    Error::Data(format!("{}: {what}", path.display()))
}

fn index_list(path: &Path, v: &Value, what: &str) -> Result<Vec<Vec<(usize, Value)>>> {
    let calls = v
        .as_array()
        .ok_or_else(|| bad(path, &format!("`{what}` is not a list of calls")))?;
    calls
        .iter()
        .enumerate()
        .map(|(c, call)| {
            call.as_array()
                .ok_or_else(|| bad(path, &format!("`{what}[{c}]` is not a list")))?
                .iter()
                .map(|e| {
                    let i = e[0].as_u64().ok_or_else(|| {
                        bad(path, &format!("`{what}[{c}]`: entry {e} has no index"))
                    })?;
                    Ok((i as usize, e[1].clone()))
                })
                .collect()
        })
        .collect()
}

impl KinkReplay {
    /// Reads a case's kinks file.
    pub fn open(path: &Path) -> Result<KinkReplay> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let v: Value =
            serde_json::from_str(&text).map_err(|e| Error::parse(path, e.line(), e.to_string()))?;
        let tolerance = v["tolerance"]
            .as_f64()
            .filter(|t| t.is_finite() && *t > 0.0)
            .ok_or_else(|| bad(path, "`tolerance` is not a positive number"))?;
        let g = |k: &str| {
            v["pool"][k]
                .as_u64()
                .map(|x| x as usize)
                .ok_or_else(|| bad(path, &format!("`pool.{k}` is missing")))
        };
        let pool_geometry = (g("kernel")?, g("stride")?, g("padding")?);
        if pool_geometry.0 == 0 || pool_geometry.1 == 0 {
            return Err(bad(path, "`pool` kernel and stride must be positive"));
        }
        let relu = index_list(path, &v["relu"], "relu")?
            .into_iter()
            .map(|call| {
                call.into_iter()
                    .map(|(i, d)| {
                        d.as_bool()
                            .map(|d| (i, d))
                            .ok_or_else(|| bad(path, &format!("relu entry {i}: no decision")))
                    })
                    .collect::<Result<Vec<_>>>()
            })
            .collect::<Result<Vec<_>>>()?;
        let pool = index_list(path, &v["max_pool2d"], "max_pool2d")?
            .into_iter()
            .map(|call| {
                call.into_iter()
                    .map(|(o, w)| {
                        w.as_u64()
                            .map(|w| (o, w as usize))
                            .ok_or_else(|| bad(path, &format!("max_pool2d entry {o}: no winner")))
                    })
                    .collect::<Result<Vec<_>>>()
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(KinkReplay {
            tolerance,
            relu,
            pool,
            pool_geometry,
        })
    }

    /// Installs the replay on `tape` (before the forward pass). The returned statistics fill in
    /// as the ops run; an index outside its op's input is reported there as an error message.
    pub fn install(self, tape: &Tape) -> Rc<RefCell<(KinkStats, Vec<String>)>> {
        let out = Rc::new(RefCell::new((KinkStats::default(), Vec::new())));
        let sink = out.clone();
        tape.set_input_hook(Box::new(move |op, x| {
            let mut s = sink.borrow_mut();
            let (stats, errors) = &mut *s;
            match op {
                "relu" => {
                    let call = stats.relu_calls;
                    stats.relu_calls += 1;
                    let list = self.relu.get(call).map(Vec::as_slice).unwrap_or(&[]);
                    if let Err(e) = self.replay_relu(x, list, stats) {
                        errors.push(format!("ReLU call {call}: {e}"));
                    }
                }
                "max_pool2d" => {
                    let call = stats.pool_calls;
                    stats.pool_calls += 1;
                    let list = self.pool.get(call).map(Vec::as_slice).unwrap_or(&[]);
                    if let Err(e) = self.replay_pool(x, list, stats) {
                        errors.push(format!("max-pool call {call}: {e}"));
                    }
                }
                _ => {}
            }
        }));
        out
    }

    fn replay_relu(
        &self,
        x: &mut Tensor,
        list: &[(usize, bool)],
        stats: &mut KinkStats,
    ) -> std::result::Result<(), String> {
        let d = x.data_mut();
        let rms =
            (d.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / d.len().max(1) as f64).sqrt();
        let near = self.tolerance * rms / 10.0;
        let mut listed = vec![false; d.len()];
        for &(i, pass) in list {
            let v = d.get_mut(i).ok_or_else(|| {
                format!("index {i} outside an input of {} elements", listed.len())
            })?;
            listed[i] = true;
            stats.relu_listed += 1;
            if (*v > 0.0) != pass {
                stats.relu_flipped += 1;
            }
            // The smallest change that takes the reference's branch: relu'(x) is x > 0.
            *v = if pass {
                v.max(f32::MIN_POSITIVE)
            } else {
                v.min(0.0)
            };
        }
        stats.relu_unlisted += d
            .iter()
            .zip(&listed)
            .filter(|&(&v, &l)| !l && f64::from(v).abs() < near)
            .count();
        Ok(())
    }

    fn replay_pool(
        &self,
        x: &mut Tensor,
        list: &[(usize, usize)],
        stats: &mut KinkStats,
    ) -> std::result::Result<(), String> {
        let s = x.shape().to_vec();
        let [n, c, h, w] = s[..] else {
            return Err(format!("expected an [N,C,H,W] input, got {s:?}"));
        };
        let (k, st, p) = self.pool_geometry;
        let out_dim = |len: usize| (len + 2 * p).checked_sub(k).map(|v| v / st + 1);
        let (Some(ho), Some(wo)) = (out_dim(h), out_dim(w)) else {
            return Err(format!("window {k} larger than the padded input {s:?}"));
        };
        let d = x.data_mut();
        for &(o, winner) in list {
            if o >= n * c * ho * wo || winner >= d.len() {
                return Err(format!("entry ({o}, {winner}) outside input {s:?}"));
            }
            let (plane, rest) = (o / (ho * wo), o % (ho * wo));
            let (oi, oj) = (rest / wo, rest % wo);
            let window: Vec<usize> = (0..k)
                .flat_map(|a| (0..k).map(move |b| (a, b)))
                .filter_map(|(a, b)| {
                    let i = (oi * st + a).checked_sub(p).filter(|&i| i < h)?;
                    let j = (oj * st + b).checked_sub(p).filter(|&j| j < w)?;
                    Some(plane * h * w + i * w + j)
                })
                .collect();
            if !window.contains(&winner) {
                return Err(format!(
                    "winner {winner} is not in the window of output {o}"
                ));
            }
            stats.pool_listed += 1;
            // The first maximum in row-major window order wins, as in the op's tie rule.
            let first_max = window
                .iter()
                .copied()
                .fold(None, |best: Option<usize>, i| match best {
                    Some(b) if d[b] >= d[i] => Some(b),
                    _ => Some(i),
                })
                .unwrap_or(winner);
            if first_max != winner {
                stats.pool_flipped += 1;
                let others = window
                    .iter()
                    .filter(|&&i| i != winner)
                    .map(|&i| d[i])
                    .fold(f32::NEG_INFINITY, f32::max);
                d[winner] = others.next_up();
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn replay(relu: Vec<Vec<(usize, bool)>>, pool: Vec<Vec<(usize, usize)>>) -> KinkReplay {
        KinkReplay {
            tolerance: 1e-3,
            relu,
            pool,
            pool_geometry: (3, 2, 1),
        }
    }

    #[test]
    fn relu_decisions_are_replayed_and_counted() {
        let tape = Tape::new();
        let stats = replay(vec![vec![(0, true), (1, false), (2, true)]], vec![]).install(&tape);
        let x = tape.leaf(Tensor::from_vec(&[4], vec![-1e-9, 1e-9, 2e-9, 3.0]));
        let y = x.relu();
        let g = tape.backward(y.sum());
        // The reference passed 0 and 2 and blocked 1: the gradient follows it, not the signs here.
        assert_eq!(g.get(x).unwrap().data(), &[1.0, 0.0, 1.0, 1.0]);
        let (s, errors) = &*stats.borrow();
        assert!(errors.is_empty(), "{errors:?}");
        assert_eq!(
            (s.relu_calls, s.relu_listed, s.relu_flipped, s.relu_unlisted),
            (1, 3, 2, 0)
        );
    }

    #[test]
    fn unlisted_near_zero_inputs_are_counted() {
        let tape = Tape::new();
        let stats = replay(vec![vec![]], vec![]).install(&tape);
        let x = tape.leaf(Tensor::from_vec(&[3], vec![1e-12, 1.0, -1.0]));
        let _ = x.relu();
        assert_eq!(stats.borrow().0.relu_unlisted, 1);
    }

    #[test]
    fn max_pool_winner_is_replayed() {
        // One 1×1×2×2 plane, 3/2/1 pooling → one output whose window is the whole plane.
        let tape = Tape::new();
        let stats = replay(vec![], vec![vec![(0, 3)]]).install(&tape);
        let x = tape.leaf(Tensor::from_vec(&[1, 1, 2, 2], vec![1.0, 0.5, 0.2, 1.0]));
        let y = x.max_pool2d(3, 2, 1);
        let g = tape.backward(y.sum());
        assert_eq!(g.get(x).unwrap().data(), &[0.0, 0.0, 0.0, 1.0]);
        let (s, errors) = &*stats.borrow();
        assert!(errors.is_empty(), "{errors:?}");
        assert_eq!((s.pool_listed, s.pool_flipped), (1, 1));
    }

    #[test]
    fn out_of_range_entries_are_errors() {
        let tape = Tape::new();
        let stats = replay(vec![vec![(9, true)]], vec![]).install(&tape);
        let x = tape.leaf(Tensor::from_vec(&[2], vec![1.0, 2.0]));
        let _ = x.relu();
        assert_eq!(stats.borrow().1.len(), 1);
    }
}
