use super::*;

#[test]
fn polynomial_helpers_agree_with_direct_evaluation() {
    let p = Poly::new(&[0.3, -1.2, 2.5, 0.7, -0.4]);
    let q = p.compose_linear(0.25, 0.5);
    for x in [0.0, 0.1, 0.5, 0.9, 1.0] {
        assert!((q.eval(x) - p.eval(0.25 + 0.5 * x)).abs() < 1e-14);
    }
    let (lo, hi) = p.hull();
    for k in 0..=1000 {
        let v = p.eval(k as f64 / 1000.0);
        assert!(v >= lo && v <= hi);
    }
    let m = p.mul(&Poly::new(&[1.0, 2.0]));
    assert!((m.eval(0.3) - p.eval(0.3) * 1.6).abs() < 1e-14);
    assert!((p.deriv().eval(0.3) - (-1.2 + 5.0 * 0.3 + 2.1 * 0.09 - 1.6 * 0.027)).abs() < 1e-14);
}

#[test]
fn cubic_matches_the_basis() {
    let c = [0.3, -0.2, 1.1, 0.5];
    let p = cubic(c);
    for t in [0.0, 0.2, 0.7, 1.0] {
        let b = crate::spline::basis(t, 0);
        let v: f64 = (0..4).map(|k| b[k] * c[k]).sum();
        assert!((p.eval(t) - v).abs() < 1e-15);
    }
}
