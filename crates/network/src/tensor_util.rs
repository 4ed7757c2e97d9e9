//! Small checks on input tensors shared by the modules: they turn a tensor that libtorch would
//! reject with a panic into a typed error naming the input.

use tch::Tensor;

use crate::{NetworkError, Result};

/// Errors unless every entry of `t` is finite.
///
/// Read from the extremes: `aminmax` propagates a NaN and shows an infinity, so both are
/// finite exactly when every entry is. One pass without a temporary (`isfinite().all()`
/// writes a mask and reduces it: 2.2 ms against 0.14 for the features of a 256 x 256 pair,
/// two libtorch threads).
pub(crate) fn ensure_finite(t: &Tensor, name: &'static str) -> Result<()> {
    if t.numel() == 0 || !t.is_floating_point() {
        return Ok(());
    }
    let (low, high) = tch::no_grad(|| t.flatten(0, -1).aminmax(None::<i64>, false));
    let all_finite = [low, high].iter().all(|x| x.double_value(&[]).is_finite());
    if all_finite {
        Ok(())
    } else {
        Err(NetworkError::InputValue {
            name,
            reason: "holds NaN or infinite values".to_string(),
        })
    }
}

/// Whether an op on `t` would track a gradient: unless gradients are off or nothing needs
/// one (a view of a variable reports its own flag even then, so an op is tried on one entry).
pub(crate) fn tracks_gradient(t: &Tensor) -> bool {
    t.numel() > 0 && (t.flatten(0, -1).narrow(0, 0, 1) * 1.0).requires_grad()
}

/// Errors unless `t`'s shape equals `expected`, where `None` matches any extent.
pub(crate) fn ensure_shape(t: &Tensor, name: &'static str, expected: &[Option<i64>]) -> Result<()> {
    let size = t.size();
    let ok = size.len() == expected.len()
        && size
            .iter()
            .zip(expected)
            .all(|(s, e)| e.is_none_or(|e| e == *s));
    if ok {
        Ok(())
    } else {
        let text: Vec<String> = expected
            .iter()
            .map(|e| e.map_or("_".to_string(), |e| e.to_string()))
            .collect();
        Err(NetworkError::InputShape {
            name,
            found: size,
            expected: format!("[{}]", text.join(", ")),
        })
    }
}

/// Errors unless `t` is a floating-point tensor with finite entries.
pub(crate) fn ensure_float(t: &Tensor, name: &'static str) -> Result<()> {
    if !t.is_floating_point() {
        return Err(NetworkError::InputValue {
            name,
            reason: format!("kind {:?} is not a floating-point kind", t.kind()),
        });
    }
    ensure_finite(t, name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn any_nan_or_infinity_is_refused_and_large_finite_values_pass() {
        for kind in [Kind::Float, Kind::Double, Kind::Half] {
            let base = Tensor::randn([3, 5, 7], (Kind::Float, Device::Cpu)).to_kind(kind);
            assert!(ensure_finite(&base, "t").is_ok());
            let largest = if kind == Kind::Half { 65504.0 } else { 3.0e38 };
            let extremes = base.copy();
            let _ = extremes.get(0).get(0).fill_(largest);
            let _ = extremes.get(2).get(4).fill_(-largest);
            assert!(ensure_finite(&extremes, "t").is_ok(), "{kind:?}");
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                for index in [0, 52, 104] {
                    let t = base.copy();
                    let _ = t.view([-1]).get(index).fill_(bad);
                    match ensure_finite(&t, "t") {
                        Err(NetworkError::InputValue { name, reason }) => {
                            assert_eq!(name, "t");
                            assert!(reason.contains("NaN or infinite"));
                        }
                        other => panic!("{kind:?} {bad} at {index}: {other:?}"),
                    }
                }
            }
        }
        // Empty and integer tensors hold nothing to check.
        assert!(ensure_finite(&Tensor::zeros([0], (Kind::Float, Device::Cpu)), "t").is_ok());
        assert!(ensure_finite(&Tensor::ones([4], (Kind::Int64, Device::Cpu)), "t").is_ok());
        // A non-contiguous view is read as it is.
        let t = Tensor::randn([4, 6], (Kind::Float, Device::Cpu));
        let _ = t.get(3).get(5).fill_(f64::NAN);
        assert!(ensure_finite(&t.transpose(0, 1), "t").is_err());
    }
}
