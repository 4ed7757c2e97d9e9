//! Smoke test of the libtorch route: a tensor operation on the CPU.

use tch::{Device, Kind, Tensor};

#[test]
fn matrix_product_on_cpu_matches_hand_computation() {
    let a = Tensor::from_slice(&[1.0f64, 2.0, 3.0, 4.0]).reshape([2, 2]);
    let b = Tensor::from_slice(&[5.0f64, 6.0, 7.0, 8.0]).reshape([2, 2]);
    let c = a.matmul(&b).to_device(Device::Cpu).to_kind(Kind::Double);
    let values: Vec<f64> = Vec::<f64>::try_from(c.flatten(0, -1)).expect("tensor to vec");
    assert_eq!(values, vec![19.0, 22.0, 43.0, 50.0]);
}

#[test]
fn autograd_gradient_of_sum_of_squares() {
    let x = Tensor::from_slice(&[1.0f64, -2.0, 3.0]).set_requires_grad(true);
    let y = (&x * &x).sum(Kind::Double);
    y.backward();
    let grad: Vec<f64> = Vec::<f64>::try_from(x.grad()).expect("grad to vec");
    assert_eq!(grad, vec![2.0, -4.0, 6.0]);
}
