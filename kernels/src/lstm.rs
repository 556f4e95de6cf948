//! One step of an LSTM, PyTorch's `nn.LSTMCell` (names weight_ih, weight_hh, bias_ih,
//! bias_hh; gates stacked in the order i, f, g, o):
//!   z  = x W_ihᵀ + b_ih + h W_hhᵀ + b_hh                 z: [B, 4H]
//!   i = σ(z_i),  f = σ(z_f),  g = tanh(z_g),  o = σ(z_o)
//!   c' = f ⊙ c + i ⊙ g
//!   h' = o ⊙ tanh(c')

use crate::activation::sigmoid;
use crate::linear::{linear_backward, linear_forward, LinearParams};
use crate::simd::simd_dispatch;
use crate::{join_for_work, Float, Par};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LstmCellParams {
    pub batch: usize,
    pub input_size: usize,
    pub hidden_size: usize,
    /// weight_ih and weight_hh are stored transposed, [I, 4H] and [H, 4H] (linear.rs).
    pub weights_transposed: bool,
}

/// The weights of one cell, PyTorch's layouts.
#[derive(Clone, Copy)]
pub struct LstmWeights<'a, T> {
    pub weight_ih: &'a [T], // [4H, I]  ([I, 4H] when transposed)
    pub weight_hh: &'a [T], // [4H, H]  ([H, 4H] when transposed)
    pub bias_ih: &'a [T],   // [4H]
    pub bias_hh: &'a [T],   // [4H]
}

impl LstmCellParams {
    /// The input and the hidden product as linear layers.
    fn products(&self) -> (LinearParams, LinearParams) {
        let (b, hs, t) = (self.batch, self.hidden_size, self.weights_transposed);
        (
            LinearParams { weight_transposed: t, ..LinearParams::new(b, self.input_size, 4 * hs) },
            LinearParams { weight_transposed: t, ..LinearParams::new(b, hs, 4 * hs) },
        )
    }
}

/// The input and hidden products run side by side (`join_for_work`: two threads when
/// `par` has them and the products are large enough to share).
pub fn lstm_cell_forward<T: Float>(
    h_out: &mut [T],  // [B, H]
    c_out: &mut [T],  // [B, H]
    gates: &mut [T],  // [B, 4H]: i, f, g, o after their activations (saved)
    tanh_c: &mut [T], // [B, H]: tanh(c') (saved)
    x: &[T],          // [B, I]
    h: &[T],          // [B, H]
    c: &[T],          // [B, H]
    w: &LstmWeights<'_, T>,
    p: &LstmCellParams,
    par: Par,
) {
    let (b, hs) = (p.batch, p.hidden_size);
    // z = (x W_ihᵀ + b_ih) + (h W_hhᵀ + b_hh)
    let mut z_hh = vec![T::ZERO; b * 4 * hs]; // [B, 4H]
    let (ih, hh) = p.products();
    join_for_work(
        par,
        b * 4 * hs * (p.input_size + hs),
        |par| linear_forward(gates, x, w.weight_ih, Some(w.bias_ih), &ih, par),
        |par| linear_forward(&mut z_hh, h, w.weight_hh, Some(w.bias_hh), &hh, par),
    );
    for r in 0..b {
        let rows = r * 4 * hs..(r + 1) * 4 * hs;
        let state = r * hs..(r + 1) * hs;
        lstm_pointwise_forward(
            &mut gates[rows.clone()],
            &mut c_out[state.clone()],
            &mut tanh_c[state.clone()],
            &mut h_out[state.clone()],
            &z_hh[rows],
            &c[state],
        );
    }
}

simd_dispatch!(pub(crate) fn lstm_pointwise_forward<T>(z: &mut [T], c_out: &mut [T], tanh_c: &mut [T], h_out: &mut [T], z_hh: &[T], c: &[T]) => lstm_pointwise_forward_body);

/// One row: z ← activated gates (z + z_hh in, [i, f, g, o] out), then c', tanh(c'), h'.
/// Branch-free sigmoid and tanh, so the loop vectorizes.
#[inline(always)]
fn lstm_pointwise_forward_body<T: Float>(
    z: &mut [T],      // [4H]
    c_out: &mut [T],  // [H]
    tanh_c: &mut [T], // [H]
    h_out: &mut [T],  // [H]
    z_hh: &[T],       // [4H]
    c: &[T],          // [H]
) {
    let hs = c.len();
    let (zi, rest) = z.split_at_mut(hs);
    let (zf, rest) = rest.split_at_mut(hs);
    let (zg, zo) = rest.split_at_mut(hs);
    let (hi, rest) = z_hh.split_at(hs);
    let (hf, rest) = rest.split_at(hs);
    let (hg, ho) = rest.split_at(hs);
    for j in 0..hs {
        let (i, f) = (sigmoid(zi[j] + hi[j]), sigmoid(zf[j] + hf[j]));
        let (g, o) = ((zg[j] + hg[j]).tanh(), sigmoid(zo[j] + ho[j]));
        (zi[j], zf[j], zg[j], zo[j]) = (i, f, g, o);
        let c_new = f * c[j] + i * g;
        let t = c_new.tanh();
        c_out[j] = c_new;
        tanh_c[j] = t;
        h_out[j] = o * t;
    }
}

/// The gradients of h' and c' may each be absent (zero).
///   dc_total = dc' + dh' ⊙ o ⊙ (1 − tanh²(c'))
///   do = dh' ⊙ tanh(c'),  di = dc_total ⊙ g,  dg = dc_total ⊙ i,  df = dc_total ⊙ c
///   dc += dc_total ⊙ f
///   dz = [di·i(1−i), df·f(1−f), dg·(1−g²), do·o(1−o)]
///   dx += dz W_ih,  dh += dz W_hh,  dW_ih += dzᵀ x,  dW_hh += dzᵀ h,  db_ih += Σ dz,  db_hh += Σ dz
pub struct LstmCellGrads<'a, T> {
    pub dx: Option<&'a mut [T]>,         // [B, I]
    pub dh: Option<&'a mut [T]>,         // [B, H]
    pub dc: Option<&'a mut [T]>,         // [B, H]
    pub dweight_ih: Option<&'a mut [T]>, // [4H, I]
    pub dweight_hh: Option<&'a mut [T]>, // [4H, H]
    pub dbias_ih: Option<&'a mut [T]>,   // [4H]
    pub dbias_hh: Option<&'a mut [T]>,   // [4H]
}

simd_dispatch!(pub(crate) fn lstm_pointwise_backward<T>(dz: &mut [T], dc_prev: &mut [T], dh_out: &[T], dc_out: &[T], gates: &[T], tanh_c: &[T], c: &[T]) => lstm_pointwise_backward_body);

/// One row: dz (overwritten) and dc_prev (accumulated) from the gradients of h' and c'.
#[inline(always)]
fn lstm_pointwise_backward_body<T: Float>(
    dz: &mut [T],      // [4H]
    dc_prev: &mut [T], // [H]   += dc_total ⊙ f
    dh_out: &[T],      // [H]
    dc_out: &[T],      // [H]
    gates: &[T],       // [4H] activated i, f, g, o
    tanh_c: &[T],      // [H]
    c: &[T],           // [H]  the old cell state
) {
    let hs = c.len();
    for j in 0..hs {
        let (i, f, g, o) = (gates[j], gates[hs + j], gates[2 * hs + j], gates[3 * hs + j]);
        let t = tanh_c[j];
        let dh = dh_out[j];
        let dc_total = dc_out[j] + dh * o * (T::ONE - t * t);
        let (d_o, d_i, d_g, d_f) = (dh * t, dc_total * g, dc_total * i, dc_total * c[j]);
        dc_prev[j] += dc_total * f;
        dz[j] = d_i * i * (T::ONE - i);
        dz[hs + j] = d_f * f * (T::ONE - f);
        dz[2 * hs + j] = d_g * (T::ONE - g * g);
        dz[3 * hs + j] = d_o * o * (T::ONE - o);
    }
}

/// The input side (dx, dW_ih, db_ih) and the hidden side (dh, dW_hh, db_hh) run side by
/// side (`join_for_work`): their outputs are disjoint.
pub fn lstm_cell_backward<T: Float>(
    grads: LstmCellGrads<'_, T>,
    dh_out: Option<&[T]>, // [B, H]
    dc_out: Option<&[T]>, // [B, H]
    gates: &[T],          // [B, 4H] (saved)
    tanh_c: &[T],         // [B, H] (saved)
    x: &[T],              // [B, I]
    h: &[T],              // [B, H]
    c: &[T],              // [B, H]
    w: &LstmWeights<'_, T>,
    p: &LstmCellParams,
    par: Par,
) {
    let (b, hs) = (p.batch, p.hidden_size);
    let mut dz = vec![T::ZERO; b * 4 * hs];
    let LstmCellGrads { dx, dh, dc, dweight_ih, dweight_hh, dbias_ih, dbias_hh } = grads;
    // Absent gradients are zeros here; dc of the old state is accumulated into a scratch
    // when it is not wanted.
    let zeros = vec![T::ZERO; b * hs];
    let (dh_out, dc_out) = (dh_out.unwrap_or(&zeros), dc_out.unwrap_or(&zeros));
    let mut dc_scratch = Vec::new();
    let dc = match dc {
        Some(dc) => dc,
        None => {
            dc_scratch.resize(b * hs, T::ZERO);
            &mut dc_scratch[..]
        }
    };
    for r in 0..b {
        let (rows, state) = (r * 4 * hs..(r + 1) * 4 * hs, r * hs..(r + 1) * hs);
        lstm_pointwise_backward(
            &mut dz[rows.clone()],
            &mut dc[state.clone()],
            &dh_out[state.clone()],
            &dc_out[state.clone()],
            &gates[rows],
            &tanh_c[state.clone()],
            &c[state],
        );
    }
    let (ih, hh) = p.products();
    let dz = &dz;
    join_for_work(
        par,
        2 * b * 4 * hs * (p.input_size + hs),
        |par| linear_backward(dx, dweight_ih, dbias_ih, dz, x, w.weight_ih, &ih, par),
        |par| linear_backward(dh, dweight_hh, dbias_hh, dz, h, w.weight_hh, &hh, par),
    );
}

/// The reference forward: every gate's dot products written out.
pub fn lstm_cell_naive<T: Float>(
    h_out: &mut [T],
    c_out: &mut [T],
    x: &[T],
    h: &[T],
    c: &[T],
    w: &LstmWeights<'_, T>,
    p: &LstmCellParams,
) {
    let (isz, hs) = (p.input_size, p.hidden_size);
    let at = |m: &[T], row: usize, k: usize, cols: usize| {
        if p.weights_transposed {
            m[k * 4 * hs + row]
        } else {
            m[row * cols + k]
        }
    };
    for r in 0..p.batch {
        let pre = |gate: usize, j: usize| {
            let row = gate * hs + j;
            let mut acc = w.bias_ih[row] + w.bias_hh[row];
            for k in 0..isz {
                acc += at(w.weight_ih, row, k, isz) * x[r * isz + k];
            }
            for k in 0..hs {
                acc += at(w.weight_hh, row, k, hs) * h[r * hs + k];
            }
            acc
        };
        for j in 0..hs {
            let (i, f, g, o) = (sigmoid(pre(0, j)), sigmoid(pre(1, j)), pre(2, j).tanh(), sigmoid(pre(3, j)));
            let c_new = f * c[r * hs + j] + i * g;
            c_out[r * hs + j] = c_new;
            h_out[r * hs + j] = o * c_new.tanh();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn fast_lstm_cell_matches_naive(batch in 1usize..5, input_size in 1usize..20, hidden in 1usize..20, transposed: bool, seed: u64) {
            let p = LstmCellParams { batch, input_size, hidden_size: hidden, weights_transposed: transposed };
            let (wih, whh) = (random_vec(seed, 4 * hidden * input_size), random_vec(seed ^ 1, 4 * hidden * hidden));
            let (bih, bhh) = (random_vec(seed ^ 2, 4 * hidden), random_vec(seed ^ 3, 4 * hidden));
            let w = LstmWeights { weight_ih: &wih, weight_hh: &whh, bias_ih: &bih, bias_hh: &bhh };
            let (x, h, c) = (random_vec(seed ^ 4, batch * input_size), random_vec(seed ^ 5, batch * hidden), random_vec(seed ^ 6, batch * hidden));
            let (mut h_f, mut c_f, mut gates, mut tanh_c) = (vec![0.0; batch * hidden], vec![0.0; batch * hidden], vec![0.0; batch * 4 * hidden], vec![0.0; batch * hidden]);
            let (mut h_n, mut c_n) = (h_f.clone(), c_f.clone());
            lstm_cell_forward(&mut h_f, &mut c_f, &mut gates, &mut tanh_c, &x, &h, &c, &w, &p, Par::Seq);
            lstm_cell_naive(&mut h_n, &mut c_n, &x, &h, &c, &w, &p);
            assert_close(&h_f, &h_n, 1e-5, "h'");
            assert_close(&c_f, &c_n, 1e-5, "c'");
        }
    }

    /// h' and c' with every input's gradient (x, h, c, both weights, both biases)
    /// against central differences in f64, for both weight layouts.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        for transposed in [false, true] {
            let (b, i, hs) = (2, 3, 4);
            let p = LstmCellParams { batch: b, input_size: i, hidden_size: hs, weights_transposed: transposed };
            let sizes = [b * i, b * hs, b * hs, 4 * hs * i, 4 * hs * hs, 4 * hs, 4 * hs];
            let inputs: Vec<Vec<f64>> =
                sizes.iter().enumerate().map(|(k, &n)| random_f64(k as u64 + 10, n, -1.0, 1.0)).collect();
            let forward = |v: &[Vec<f64>]| {
                let w = LstmWeights { weight_ih: &v[3], weight_hh: &v[4], bias_ih: &v[5], bias_hh: &v[6] };
                let (mut h, mut c) = (vec![0.0; b * hs], vec![0.0; b * hs]);
                let (mut gates, mut tanh_c) = (vec![0.0; 4 * b * hs], vec![0.0; b * hs]);
                lstm_cell_forward(&mut h, &mut c, &mut gates, &mut tanh_c, &v[0], &v[1], &v[2], &w, &p, Par::Seq);
                (h, c, gates, tanh_c)
            };
            check_gradients(
                &format!("lstm_cell (weights transposed: {transposed})"),
                &inputs,
                &[0, 1, 2, 3, 4, 5, 6],
                |v| {
                    let (h, c, ..) = forward(v);
                    [h, c].concat()
                },
                |v, dy, g| {
                    let (_, _, gates, tanh_c) = forward(v);
                    let w = LstmWeights { weight_ih: &v[3], weight_hh: &v[4], bias_ih: &v[5], bias_hh: &v[6] };
                    let [dx, dh, dc, dweight_ih, dweight_hh, dbias_ih, dbias_hh] = g else { unreachable!() };
                    let grads = LstmCellGrads {
                        dx: Some(dx),
                        dh: Some(dh),
                        dc: Some(dc),
                        dweight_ih: Some(dweight_ih),
                        dweight_hh: Some(dweight_hh),
                        dbias_ih: Some(dbias_ih),
                        dbias_hh: Some(dbias_hh),
                    };
                    let (dh_out, dc_out) = dy.split_at(b * hs);
                    let (x, h, c) = (&v[0], &v[1], &v[2]);
                    lstm_cell_backward(grads, Some(dh_out), Some(dc_out), &gates, &tanh_c, x, h, c, &w, &p, Par::Seq);
                },
            );
        }
    }
}
