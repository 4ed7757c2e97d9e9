//! Small checks on input tensors shared by the modules: they turn a tensor that libtorch would
//! reject with a panic into a typed error naming the input.

use tch::Tensor;

use crate::{NetworkError, Result};

/// Errors unless every entry of `t` is finite.
pub(crate) fn ensure_finite(t: &Tensor, name: &'static str) -> Result<()> {
    if t.numel() == 0 || !t.is_floating_point() {
        return Ok(());
    }
    let all_finite = t.isfinite().all().int64_value(&[]) != 0;
    if all_finite {
        Ok(())
    } else {
        Err(NetworkError::InputValue {
            name,
            reason: "holds NaN or infinite values".to_string(),
        })
    }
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
