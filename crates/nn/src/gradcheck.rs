//! Gradient checks of layers with respect to their parameters.

use smg_autodiff::{
    GradcheckError, GradcheckOptions, GradcheckReport, Gradients, ParamId, Var, project_to_scalar,
};

use crate::session::{Mode, Session};
use crate::store::{Kind, ParamStore};

/// Checks the gradients of every trainable parameter in `store` (an `f64` copy of a model's
/// store, see [`ParamStore::cast`]) against central differences of `f`'s output.
///
/// `f` builds the forward pass on a session begun in `mode` with gradient recording on and a
/// fixed dropout seed (so dropout masks are the same in every evaluation). A non-scalar output
/// is reduced with [`project_to_scalar`]. In the returned error, `input` is the parameter id.
pub fn gradcheck_params<F>(
    store: &ParamStore<f64>,
    mode: Mode,
    opts: GradcheckOptions,
    f: F,
) -> Result<GradcheckReport, GradcheckError>
where
    F: Fn(&mut Session<f64>, &ParamStore<f64>) -> Var,
{
    let mut s = Session::<f64>::new();
    let eval = |s: &mut Session<f64>, p: &ParamStore<f64>| -> (Var, f64) {
        s.begin_recording(mode, opts.seed);
        let out = f(s, p);
        let loss = project_to_scalar(&mut s.tape, out, opts.seed);
        (loss, s.tape.scalar(loss))
    };
    let (loss, _) = eval(&mut s, store);
    let mut grads = Gradients::new();
    s.tape.backward(loss, &mut grads);

    let mut work = store.clone();
    let mut report = GradcheckReport::default();
    let ids: Vec<ParamId> = store.param_ids().collect();
    for id in ids {
        debug_assert_eq!(store.kind(id), Kind::Param);
        let (r, c) = (store.value(id).nrows(), store.value(id).ncols());
        for col in 0..c {
            for row in 0..r {
                let x0 = store.value(id)[(row, col)];
                work.value_mut(id)[(row, col)] = x0 + opts.step;
                let (_, fp) = eval(&mut s, &work);
                work.value_mut(id)[(row, col)] = x0 - opts.step;
                let (_, fm) = eval(&mut s, &work);
                work.value_mut(id)[(row, col)] = x0;
                let numeric = (fp - fm) / (2.0 * opts.step);
                let analytic = grads.get(id).map_or(0.0, |g| g[(row, col)]);
                let err = (analytic - numeric).abs();
                let tol = opts.atol + opts.rtol * analytic.abs().max(numeric.abs());
                if err > tol || !err.is_finite() {
                    return Err(GradcheckError {
                        input: id.index(),
                        row,
                        col,
                        analytic,
                        numeric,
                    });
                }
                report.max_abs_error = report.max_abs_error.max(err);
                report.checked += 1;
            }
        }
    }
    Ok(report)
}
