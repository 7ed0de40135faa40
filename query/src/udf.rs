//! Rust scalar UDFs that the SQL views call. Each wraps one function of
//! [`crate::kinematics`]; a NULL argument gives NULL.
//!
//! | SQL | returns |
//! |---|---|
//! | `ttc_cv(dx_m, dy_m, dvx_mps, dvy_mps, collision_distance_m, horizon_s)` | classical TTC, s |
//! | `time_to_crossing(ax, ay, avx, avy, bx, by, bvx, bvy, horizon_s)` | a's time to the crossing point, s |
//! | `severity_index(ttc_s, pet_s)` | SI in [0, 1] |
//! | `risk_level(phi, moderate, high, fatal_injury)` | none / moderate / high / fatal_injury |

use std::sync::Arc;

use arrow::array::{Array, ArrayRef, Float64Array, StringArray};
use arrow::datatypes::DataType;
use datafusion::common::{DataFusionError, ScalarValue};
use datafusion::logical_expr::{ColumnarValue, ScalarUDF, Volatility, create_udf};
use datafusion::prelude::SessionContext;

use crosswatch_schema::RiskLevel;

use crate::kinematics;

/// Registers every crosswatch UDF on a session.
pub fn register(ctx: &SessionContext) {
    ctx.register_udf(float_udf("ttc_cv", 6, |a| {
        kinematics::ttc_constant_velocity_s(a[0], a[1], a[2], a[3], a[4], a[5])
    }));
    ctx.register_udf(float_udf("time_to_crossing", 9, |a| {
        kinematics::time_to_crossing_s(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8])
    }));
    ctx.register_udf(float_udf("severity_index", 2, |a| {
        Some(kinematics::severity_index(a[0], a[1]))
    }));
    ctx.register_udf(risk_level_udf());
}

/// A UDF of `arity` Float64 arguments returning a nullable Float64.
fn float_udf(
    name: &'static str,
    arity: usize,
    f: impl Fn(&[f64]) -> Option<f64> + Send + Sync + 'static,
) -> ScalarUDF {
    let fun = Arc::new(move |args: &[ColumnarValue]| {
        let (arrays, n, all_scalar) = as_float_arrays(args)?;
        let mut row = vec![0.0; arrays.len()];
        let out: Float64Array = (0..n)
            .map(|i| {
                for (slot, a) in row.iter_mut().zip(&arrays) {
                    if a.is_null(i) {
                        return None;
                    }
                    *slot = a.value(i);
                }
                f(&row)
            })
            .collect();
        finish(Arc::new(out), all_scalar)
    });
    create_udf(
        name,
        vec![DataType::Float64; arity],
        DataType::Float64,
        Volatility::Immutable,
        fun,
    )
}

fn risk_level_udf() -> ScalarUDF {
    let fun = Arc::new(|args: &[ColumnarValue]| {
        let (arrays, n, all_scalar) = as_float_arrays(args)?;
        let out: StringArray = (0..n)
            .map(|i| {
                if arrays.iter().any(|a| a.is_null(i)) {
                    return None;
                }
                let v = |k: usize| arrays[k].value(i);
                Some(RiskLevel::of_phi(v(0), [v(1), v(2), v(3)]).as_str())
            })
            .collect();
        finish(Arc::new(out), all_scalar)
    });
    create_udf(
        "risk_level",
        vec![DataType::Float64; 4],
        DataType::Utf8,
        Volatility::Immutable,
        fun,
    )
}

type Arrays = (Vec<Float64Array>, usize, bool);

fn as_float_arrays(args: &[ColumnarValue]) -> datafusion::error::Result<Arrays> {
    let all_scalar = args.iter().all(|a| matches!(a, ColumnarValue::Scalar(_)));
    let arrays = ColumnarValue::values_to_arrays(args)?;
    let n = arrays.first().map(|a| a.len()).unwrap_or(1);
    let floats = arrays
        .iter()
        .map(|a| {
            a.as_any()
                .downcast_ref::<Float64Array>()
                .cloned()
                .ok_or_else(|| {
                    DataFusionError::Internal(format!("expected Float64, got {}", a.data_type()))
                })
        })
        .collect::<datafusion::error::Result<Vec<_>>>()?;
    Ok((floats, n, all_scalar))
}

fn finish(out: ArrayRef, all_scalar: bool) -> datafusion::error::Result<ColumnarValue> {
    if all_scalar {
        Ok(ColumnarValue::Scalar(ScalarValue::try_from_array(&out, 0)?))
    } else {
        Ok(ColumnarValue::Array(out))
    }
}
