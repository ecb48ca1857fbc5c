//! Tests of the value network against an independent reference, finite differences, the
//! other precision, and malformed input.

// Everything sits in `mod value_net` so that `cargo test -p controller-core value_net`
// selects these tests by name.
mod value_net {
    use controller_core::value_net::{
        log_cosh_activation, log_cosh_derivative, log_cosh_second_derivative,
        log_cosh_with_derivative, NetworkError, NetworkShape, Tensor, TensorInfo, ValueNetwork,
    };
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    // ---------------------------------------------------------------------------------------
    // Helpers
    // ---------------------------------------------------------------------------------------

    /// Random parameters at a scale where the network is far from linear but well
    /// conditioned: Xavier-uniform matrices, biases and vectors of order one. Laid out by
    /// hand from the documented order (not from `tensors()`), so that this also checks it.
    fn random_params(shape: &NetworkShape, rng: &mut ChaCha8Rng) -> Vec<f64> {
        let (d, w, r) = (shape.input_dim, shape.width, shape.rank);
        let mut p = Vec::new();
        let mut push = |p: &mut Vec<f64>, n: usize, a: f64| {
            for _ in 0..n {
                p.push(rng.random_range(-a..a));
            }
        };
        let xavier = |rows: usize, cols: usize| (6.0 / (rows + cols) as f64).sqrt();
        push(&mut p, w * d, xavier(w, d)); // K0
        push(&mut p, w, 0.5); // b0
        for _ in 1..shape.depth {
            push(&mut p, w * w, 2.0 * xavier(w, w)); // K_i
            push(&mut p, w, 0.5); // b_i
        }
        push(&mut p, w, 1.0); // w
        push(&mut p, r * d, xavier(r, d)); // A
        push(&mut p, d, 0.5); // c
        push(&mut p, 1, 1.0); // b
        assert_eq!(Some(p.len()), shape.param_count());
        p
    }

    fn random_point(n: usize, rng: &mut ChaCha8Rng) -> (f64, Vec<f64>) {
        let t = rng.random_range(0.0..1.5);
        let z = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
        (t, z)
    }

    /// The obvious evaluation of φ, straight from the formulas in docs/problems.md, with matrices
    /// as `Vec<Vec<f64>>` read from the flat vector in the documented order.
    fn reference_value(shape: &NetworkShape, params: &[f64], t: f64, z: &[f64]) -> f64 {
        let (d, w, r, nth) = (shape.input_dim, shape.width, shape.rank, shape.depth);
        let mut cursor = 0;
        let mut take = |n: usize| {
            let out = params[cursor..cursor + n].to_vec();
            cursor += n;
            out
        };
        let matrix = |flat: Vec<f64>, rows: usize, cols: usize| -> Vec<Vec<f64>> {
            (0..rows)
                .map(|i| (0..cols).map(|j| flat[i * cols + j]).collect())
                .collect()
        };
        let mut ks = Vec::new();
        let mut bs = Vec::new();
        ks.push(matrix(take(w * d), w, d));
        bs.push(take(w));
        for _ in 1..nth {
            ks.push(matrix(take(w * w), w, w));
            bs.push(take(w));
        }
        let wv = take(w);
        let a = matrix(take(r * d), r, d);
        let c = take(d);
        let b = take(1)[0];
        assert_eq!(cursor, params.len());

        let sigma = |x: f64| x.cosh().ln() + std::f64::consts::LN_2;
        let mut s = z.to_vec();
        s.push(t);
        let affine = |k: &Vec<Vec<f64>>, bias: &Vec<f64>, x: &Vec<f64>| -> Vec<f64> {
            (0..k.len())
                .map(|i| (0..x.len()).map(|j| k[i][j] * x[j]).sum::<f64>() + bias[i])
                .collect()
        };
        let mut h: Vec<f64> = affine(&ks[0], &bs[0], &s).into_iter().map(sigma).collect();
        for i in 1..nth {
            let a_i = affine(&ks[i], &bs[i], &h);
            for j in 0..w {
                h[j] += sigma(a_i[j]) / (nth - 1) as f64;
            }
        }
        let wn: f64 = (0..w).map(|j| wv[j] * h[j]).sum();
        let as_: Vec<f64> = (0..r)
            .map(|i| (0..d).map(|j| a[i][j] * s[j]).sum())
            .collect();
        let quad: f64 = 0.5 * as_.iter().map(|x| x * x).sum::<f64>();
        let lin: f64 = (0..d).map(|j| c[j] * s[j]).sum();
        wn + quad + lin + b
    }

    /// Fourth-order central difference (error O(h⁴)), so that a 1e-6 tolerance is far above
    /// the difference's own error and still far below any real mistake.
    fn derivative(f: impl Fn(f64) -> f64, x: f64) -> f64 {
        let h = 1e-3;
        (-f(x + 2.0 * h) + 8.0 * f(x + h) - 8.0 * f(x - h) + f(x - 2.0 * h)) / (12.0 * h)
    }

    fn max_abs(v: &[f64]) -> f64 {
        v.iter().fold(0.0, |m, x| m.max(x.abs()))
    }

    // ---------------------------------------------------------------------------------------
    // Shape and layout
    // ---------------------------------------------------------------------------------------

    #[test]
    fn paper_shape_and_count() {
        let quad = NetworkShape::paper(12);
        assert_eq!(
            quad,
            NetworkShape {
                input_dim: 13,
                width: 128,
                depth: 4,
                rank: 10
            }
        );
        // 128·13 + 128 + 3·(128² + 128) + 128 + 10·13 + 13 + 1
        assert_eq!(quad.param_count(), Some(51_600));
        assert_eq!(NetworkShape::paper(3).rank, 4);
        assert_eq!(NetworkShape::paper(20).rank, 10);
        assert_eq!(NetworkShape::paper(9).rank, 10);
        assert_eq!(NetworkShape::paper(8).rank, 9);
        assert_eq!(quad.state_dim(), 12);
        assert_eq!(quad.validate(), Ok(()));
    }

    #[test]
    fn param_count_formula() {
        for (d, w, nth, r) in [(2, 1, 1, 1), (5, 6, 1, 2), (4, 5, 2, 3), (13, 8, 4, 4)] {
            let shape = NetworkShape {
                input_dim: d,
                width: w,
                depth: nth,
                rank: r,
            };
            let expected = w * d + w + (nth - 1) * (w * w + w) + w + r * d + d + 1;
            assert_eq!(shape.param_count(), Some(expected));
        }
    }

    #[test]
    fn invalid_shapes_are_rejected() {
        let good = NetworkShape::paper(4);
        let cases = [
            NetworkShape { width: 0, ..good },
            NetworkShape { depth: 0, ..good },
            NetworkShape { rank: 0, ..good },
            NetworkShape {
                input_dim: 1,
                ..good
            },
            NetworkShape {
                input_dim: 0,
                ..good
            },
            NetworkShape {
                width: usize::MAX,
                ..good
            },
            NetworkShape {
                width: 1 << (usize::BITS / 2),
                ..good
            },
            NetworkShape {
                depth: usize::MAX,
                ..good
            },
            NetworkShape {
                rank: usize::MAX,
                ..good
            },
            NetworkShape {
                input_dim: usize::MAX,
                ..good
            },
        ];
        for shape in cases {
            assert_eq!(
                shape.validate(),
                Err(NetworkError::InvalidShape),
                "{shape:?}"
            );
            assert!(shape.tensors().is_err());
            assert_eq!(shape.tensor(Tensor::W), None);
        }
        assert_eq!(NetworkShape { depth: 0, ..good }.param_count(), None);
        assert_eq!(
            NetworkShape {
                width: usize::MAX,
                ..good
            }
            .param_count(),
            None
        );
    }

    #[test]
    fn tensors_follow_the_documented_order() {
        let shape = NetworkShape {
            input_dim: 5,
            width: 3,
            depth: 3,
            rank: 2,
        };
        let infos: Vec<_> = shape.tensors().unwrap().collect();
        let names: Vec<String> = infos.iter().map(|t| t.name.to_string()).collect();
        assert_eq!(
            names,
            ["K0", "b0", "K1", "b1", "K2", "b2", "w", "A", "c", "b"]
        );
        let dims: Vec<(usize, usize)> = infos.iter().map(|t| (t.rows, t.cols)).collect();
        assert_eq!(
            dims,
            [
                (3, 5),
                (3, 1),
                (3, 3),
                (3, 1),
                (3, 3),
                (3, 1),
                (3, 1),
                (2, 5),
                (5, 1),
                (1, 1)
            ]
        );
        let mut offset = 0;
        for info in &infos {
            assert_eq!(info.offset, offset, "{}", info.name);
            assert_eq!(info.range(), offset..offset + info.len());
            assert!(!info.is_empty());
            offset += info.len();
        }
        assert_eq!(Some(offset), shape.param_count());
        assert_eq!(shape.tensors().unwrap().len(), 10);
        assert_eq!(shape.tensor_count(), 10);

        // The closed-form offsets of the documentation.
        let (d, w, nth, r) = (5, 3, 3, 2);
        let p0 = w * d + w + (nth - 1) * (w * w + w);
        assert_eq!(
            shape.tensor(Tensor::K(2)).unwrap().offset,
            w * d + w + (w * w + w)
        );
        assert_eq!(
            shape.tensor(Tensor::Bias(2)).unwrap().offset,
            w * d + w + (w * w + w) + w * w
        );
        assert_eq!(shape.tensor(Tensor::W).unwrap().offset, p0);
        assert_eq!(shape.tensor(Tensor::A).unwrap().offset, p0 + w);
        assert_eq!(shape.tensor(Tensor::C).unwrap().offset, p0 + w + r * d);
        assert_eq!(shape.tensor(Tensor::B).unwrap().offset, p0 + w + r * d + d);
        assert_eq!(shape.tensor(Tensor::K(3)), None);
        assert_eq!(shape.tensor(Tensor::Bias(3)), None);
    }

    #[test]
    fn tensors_locate_the_parameters_the_network_reads() {
        // Perturbing exactly the element `tensor()` points to must change the value the way
        // the formula says: b shifts φ by the perturbation, c_n scales with t.
        const D: usize = 4;
        let shape = ValueNetwork::<f64, D, 5, 2, 3>::SHAPE;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let base = random_params(&shape, &mut rng);
        let (t, z) = random_point(D - 1, &mut rng);
        let v0 = ValueNetwork::<f64, D, 5, 2, 3>::new(&base)
            .unwrap()
            .value(t, &z)
            .unwrap();

        let mut p = base.clone();
        p[shape.tensor(Tensor::B).unwrap().offset] += 0.25;
        let v1 = ValueNetwork::<f64, D, 5, 2, 3>::new(&p)
            .unwrap()
            .value(t, &z)
            .unwrap();
        assert!((v1 - v0 - 0.25).abs() < 1e-12);

        let mut p = base.clone();
        let c = shape.tensor(Tensor::C).unwrap();
        p[c.offset + D - 1] += 0.5; // the coefficient of t (time last)
        let v2 = ValueNetwork::<f64, D, 5, 2, 3>::new(&p)
            .unwrap()
            .value(t, &z)
            .unwrap();
        assert!((v2 - v0 - 0.5 * t).abs() < 1e-12);
    }

    /// A shape from an untrusted blob may validate with 2⁴⁰ one-wide layers: a tensor's
    /// place is computed, not walked to (the walk took minutes and made the proptest
    /// below hang when it drew such a shape).
    #[test]
    fn a_tensor_of_a_shape_of_billions_of_layers_is_found_at_once() {
        let depth = 1usize << 40;
        let shape = NetworkShape {
            input_dim: 2,
            width: 1,
            depth,
            rank: 1,
        };
        assert!(shape.validate().is_ok());
        // K0 (1 × 2), b0, then 2⁴⁰ − 1 layers of K (1 × 1) and b: 3 + 2(2⁴⁰ − 1), then w.
        let head = 3 + 2 * (depth - 1);
        let at = |name| shape.tensor(name).map(|t| (t.rows, t.cols, t.offset));
        assert_eq!(at(Tensor::W), Some((1, 1, head)));
        assert_eq!(at(Tensor::A), Some((1, 2, head + 1)));
        assert_eq!(at(Tensor::C), Some((2, 1, head + 3)));
        assert_eq!(at(Tensor::B), Some((1, 1, head + 5)));
        assert_eq!(shape.param_count(), Some(head + 6));
        assert_eq!(at(Tensor::K(depth - 1)), Some((1, 1, head - 2)));
        assert_eq!(at(Tensor::Bias(depth - 1)), Some((1, 1, head - 1)));
        assert_eq!(at(Tensor::K(depth)), None);
    }

    #[test]
    fn tensor_names_display() {
        assert_eq!(Tensor::K(0).to_string(), "K0");
        assert_eq!(Tensor::K(12).to_string(), "K12");
        assert_eq!(Tensor::Bias(3).to_string(), "b3");
        assert_eq!(Tensor::W.to_string(), "w");
        assert_eq!(Tensor::A.to_string(), "A");
        assert_eq!(Tensor::C.to_string(), "c");
        assert_eq!(Tensor::B.to_string(), "b");
    }

    #[test]
    fn shape_serde_round_trip() {
        let shape = NetworkShape::paper(20);
        let mut buf = [0u8; 64];
        let bytes = postcard::to_slice(&shape, &mut buf).unwrap();
        let back: NetworkShape = postcard::from_bytes(bytes).unwrap();
        assert_eq!(back, shape);
    }

    #[test]
    fn error_display() {
        let e = NetworkError::ParameterCount {
            expected: 10,
            found: 3,
        };
        assert!(e.to_string().contains("10") && e.to_string().contains('3'));
        for e in [
            NetworkError::StateDimension {
                expected: 4,
                found: 2,
            },
            NetworkError::GradientDimension {
                expected: 4,
                found: 2,
            },
            NetworkError::InvalidShape,
            NetworkError::NonFinite,
            NetworkError::NonFiniteResult,
        ] {
            assert!(!e.to_string().is_empty());
        }
    }

    // ---------------------------------------------------------------------------------------
    // Values and gradients
    // ---------------------------------------------------------------------------------------

    fn check_against_reference<const D: usize, const W: usize, const NTH: usize, const R: usize>(
        seed: u64,
    ) {
        let shape = ValueNetwork::<f64, D, W, NTH, R>::SHAPE;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..4 {
            let params = random_params(&shape, &mut rng);
            let params32: Vec<f32> = params.iter().map(|&x| x as f32).collect();
            let net = ValueNetwork::<f64, D, W, NTH, R>::new(&params).unwrap();
            let net32 = ValueNetwork::<f32, D, W, NTH, R>::new(&params32).unwrap();
            for _ in 0..5 {
                let (t, z) = random_point(D - 1, &mut rng);
                let expected = reference_value(&shape, &params, t, &z);
                let got = net.value(t, &z).unwrap();
                assert!(
                    (got - expected).abs() <= 1e-12 * expected.abs().max(1.0),
                    "{shape:?}: {got} vs {expected}"
                );
                let z32: Vec<f32> = z.iter().map(|&x| x as f32).collect();
                let got32 = net32.value(t as f32, &z32).unwrap() as f64;
                assert!(
                    (got32 - expected).abs() <= 1e-5 * expected.abs().max(1.0),
                    "{shape:?}: f32 {got32} vs {expected}"
                );
                // value() and value_gradient() agree exactly.
                let mut g = vec![0.0; D - 1];
                assert_eq!(net.value_gradient(t, &z, &mut g).unwrap().value, got);
            }
        }
    }

    #[test]
    fn value_matches_reference() {
        check_against_reference::<13, 8, 4, 4>(1);
        check_against_reference::<5, 6, 1, 2>(2);
        check_against_reference::<4, 5, 2, 3>(3);
        check_against_reference::<2, 1, 1, 1>(4);
        check_against_reference::<7, 9, 3, 7>(5);
        check_against_reference::<13, 128, 4, 10>(6);
    }

    fn check_gradient<const D: usize, const W: usize, const NTH: usize, const R: usize>(seed: u64) {
        let shape = ValueNetwork::<f64, D, W, NTH, R>::SHAPE;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..3 {
            let params = random_params(&shape, &mut rng);
            let net = ValueNetwork::<f64, D, W, NTH, R>::new(&params).unwrap();
            for _ in 0..4 {
                let (t, z) = random_point(D - 1, &mut rng);
                let mut grad = vec![f64::NAN; D - 1];
                let vg = net.value_gradient(t, &z, &mut grad).unwrap();

                let mut fd = Vec::with_capacity(D);
                for i in 0..D - 1 {
                    fd.push(derivative(
                        |x| {
                            let mut zz = z.clone();
                            zz[i] = x;
                            net.value(t, &zz).unwrap()
                        },
                        z[i],
                    ));
                }
                fd.push(derivative(|x| net.value(x, &z).unwrap(), t));

                // The gradient-only entry point gives the same bits.
                let mut grad_only = vec![f64::NAN; D - 1];
                let dt = net.gradient(t, &z, &mut grad_only).unwrap();
                assert_eq!(grad_only, grad);
                assert_eq!(dt, vg.time_derivative);
                let mut exact = grad.clone();
                exact.push(vg.time_derivative);
                let scale = max_abs(&exact);
                assert!(scale > 1e-3, "degenerate test point");
                for (i, (e, f)) in exact.iter().zip(&fd).enumerate() {
                    let err = (e - f).abs() / scale;
                    assert!(
                        err <= 1e-6,
                        "{shape:?} component {i}: analytic {e}, finite difference {f}, rel {err:e}"
                    );
                }
            }
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        check_gradient::<13, 8, 4, 4>(10);
        check_gradient::<5, 6, 1, 2>(11);
        check_gradient::<4, 5, 2, 3>(12);
        check_gradient::<2, 1, 1, 1>(13);
        check_gradient::<7, 9, 3, 7>(14);
        check_gradient::<13, 128, 4, 10>(15);
    }

    fn check_f32_f64<const D: usize, const W: usize, const NTH: usize, const R: usize>(seed: u64) {
        let shape = ValueNetwork::<f64, D, W, NTH, R>::SHAPE;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let params = random_params(&shape, &mut rng);
        // Both precisions on the same weights: round to f32 first.
        let params32: Vec<f32> = params.iter().map(|&x| x as f32).collect();
        let params64: Vec<f64> = params32.iter().map(|&x| x as f64).collect();
        let net64 = ValueNetwork::<f64, D, W, NTH, R>::new(&params64).unwrap();
        let net32 = ValueNetwork::<f32, D, W, NTH, R>::new(&params32).unwrap();
        for _ in 0..10 {
            let (t, z) = random_point(D - 1, &mut rng);
            let t32 = t as f32;
            let z32: Vec<f32> = z.iter().map(|&x| x as f32).collect();
            let z64: Vec<f64> = z32.iter().map(|&x| x as f64).collect();
            let mut g64 = vec![0.0f64; D - 1];
            let mut g32 = vec![0.0f32; D - 1];
            let r64 = net64.value_gradient(t32 as f64, &z64, &mut g64).unwrap();
            let r32 = net32.value_gradient(t32, &z32, &mut g32).unwrap();
            let mut full64 = g64.clone();
            full64.push(r64.time_derivative);
            let mut full32: Vec<f64> = g32.iter().map(|&x| x as f64).collect();
            full32.push(r32.time_derivative as f64);
            let scale = max_abs(&full64);
            for (a, b) in full64.iter().zip(&full32) {
                assert!((a - b).abs() <= 1e-4 * scale, "f64 {a} vs f32 {b}");
            }
            assert!((r64.value - r32.value as f64).abs() <= 1e-4 * r64.value.abs().max(1.0));
        }
    }

    #[test]
    fn f32_agrees_with_f64() {
        check_f32_f64::<13, 128, 4, 10>(20);
        check_f32_f64::<13, 8, 4, 4>(21);
        check_f32_f64::<5, 6, 1, 2>(22);
    }

    #[test]
    fn paper_initialisation_gives_the_quadratic_plus_linear_value() {
        // With w = 1 and everything else at the paper's initial values except K, the value is
        // Σσ(h) + ½|As|²: a sanity check that does not depend on the reference code.
        const D: usize = 3;
        let shape = ValueNetwork::<f64, D, 2, 1, 1>::SHAPE;
        let mut p = vec![0.0; shape.param_count().unwrap()];
        // K0 = 0, b0 = 0 → h₀ = σ(0) = ln 2 for both units; w = 1 → wᵀN = 2 ln 2.
        let w = shape.tensor(Tensor::W).unwrap();
        p[w.range()].fill(1.0);
        // A = [1, 2, 3] → ½ (z0 + 2 z1 + 3 t)².
        let a = shape.tensor(Tensor::A).unwrap();
        p[a.range()].copy_from_slice(&[1.0, 2.0, 3.0]);
        let net = ValueNetwork::<f64, D, 2, 1, 1>::new(&p).unwrap();
        let (t, z) = (0.5, [0.25, -1.0]);
        let q: f64 = 0.25 - 2.0 + 1.5;
        let expected = 2.0 * std::f64::consts::LN_2 + 0.5 * q * q;
        assert!((net.value(t, &z).unwrap() - expected).abs() < 1e-15);
        let mut g = [0.0; 2];
        let vg = net.value_gradient(t, &z, &mut g).unwrap();
        assert!((g[0] - q).abs() < 1e-15 && (g[1] - 2.0 * q).abs() < 1e-15);
        assert!((vg.time_derivative - 3.0 * q).abs() < 1e-15);
    }

    // ---------------------------------------------------------------------------------------
    // Malformed input
    // ---------------------------------------------------------------------------------------

    type Small = ValueNetwork<'static, f64, 4, 5, 2, 3>;

    fn small_params() -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(30);
        random_params(&Small::SHAPE, &mut rng)
    }

    #[test]
    fn wrong_parameter_count() {
        let p = small_params();
        let n = p.len();
        for len in [0, 1, n - 1, n + 1] {
            let q = vec![0.0; len];
            let err = ValueNetwork::<f64, 4, 5, 2, 3>::new(&q).unwrap_err();
            assert_eq!(
                err,
                NetworkError::ParameterCount {
                    expected: n,
                    found: len
                }
            );
        }
    }

    #[test]
    fn wrong_state_and_gradient_lengths() {
        let p = small_params();
        let net = ValueNetwork::<f64, 4, 5, 2, 3>::new(&p).unwrap();
        for len in [0, 2, 4, 10] {
            let z = vec![0.1; len];
            assert_eq!(
                net.value(0.0, &z),
                Err(NetworkError::StateDimension {
                    expected: 3,
                    found: len
                })
            );
            let mut g = [0.0; 3];
            assert_eq!(
                net.value_gradient(0.0, &z, &mut g),
                Err(NetworkError::StateDimension {
                    expected: 3,
                    found: len
                })
            );
            let mut g = vec![0.0; len];
            assert_eq!(
                net.gradient(0.0, &[0.1; 3], &mut g),
                Err(NetworkError::GradientDimension {
                    expected: 3,
                    found: len
                })
            );
            assert_eq!(
                net.value_gradient(0.0, &[0.1; 3], &mut g),
                Err(NetworkError::GradientDimension {
                    expected: 3,
                    found: len
                })
            );
        }
    }

    #[test]
    fn non_finite_inputs_are_errors() {
        let p = small_params();
        let net = ValueNetwork::<f64, 4, 5, 2, 3>::new(&p).unwrap();
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(net.value(bad, &[0.0; 3]), Err(NetworkError::NonFinite));
            assert_eq!(
                net.value(0.0, &[0.0, bad, 0.0]),
                Err(NetworkError::NonFinite)
            );
            let mut g = [7.0; 3];
            assert_eq!(
                net.value_gradient(bad, &[0.0; 3], &mut g),
                Err(NetworkError::NonFinite)
            );
            assert_eq!(
                net.value_gradient(0.0, &[bad, 0.0, 0.0], &mut g),
                Err(NetworkError::NonFinite)
            );
            assert_eq!(
                net.gradient(bad, &[0.0; 3], &mut g),
                Err(NetworkError::NonFinite)
            );
            assert_eq!(g, [7.0; 3], "grad_z must be untouched on input errors");

            let mut q = p.clone();
            q[17] = bad;
            assert_eq!(
                ValueNetwork::<f64, 4, 5, 2, 3>::new(&q).unwrap_err(),
                NetworkError::NonFinite
            );
        }
    }

    #[test]
    fn overflow_is_an_error_not_a_panic() {
        // Finite but huge f32 weights: A s overflows, and so does the value.
        let shape = ValueNetwork::<f32, 4, 5, 2, 3>::SHAPE;
        let p = vec![1e30f32; shape.param_count().unwrap()];
        let net = ValueNetwork::<f32, 4, 5, 2, 3>::new(&p).unwrap();
        assert_eq!(
            net.value(1.0, &[1.0; 3]),
            Err(NetworkError::NonFiniteResult)
        );
        let mut g = [0.0f32; 3];
        assert_eq!(
            net.value_gradient(1.0, &[1.0; 3], &mut g),
            Err(NetworkError::NonFiniteResult)
        );
        // Huge but finite inputs overflow the same way.
        let p = small_params();
        let net = ValueNetwork::<f64, 4, 5, 2, 3>::new(&p).unwrap();
        assert_eq!(
            net.value(1e200, &[1e200; 3]),
            Err(NetworkError::NonFiniteResult)
        );
    }

    #[test]
    fn invalid_const_shapes_are_errors() {
        let p = [0.0f64; 64];
        assert_eq!(
            ValueNetwork::<f64, 1, 4, 2, 1>::new(&p).unwrap_err(),
            NetworkError::InvalidShape
        );
        assert_eq!(
            ValueNetwork::<f64, 3, 0, 2, 1>::new(&p).unwrap_err(),
            NetworkError::InvalidShape
        );
        assert_eq!(
            ValueNetwork::<f64, 3, 4, 0, 1>::new(&p).unwrap_err(),
            NetworkError::InvalidShape
        );
        assert_eq!(
            ValueNetwork::<f64, 3, 4, 2, 0>::new(&p).unwrap_err(),
            NetworkError::InvalidShape
        );
        assert_eq!(
            ValueNetwork::<f64, 0, 4, 2, 1>::new(&[]).unwrap_err(),
            NetworkError::InvalidShape
        );
    }

    #[test]
    fn paper_scratch_fits_the_stack_budget() {
        type Quad<'a> = ValueNetwork<'a, f32, 13, 128, 4, 10>;
        const { assert!(Quad::SCRATCH_BYTES < 4 * 1024) };
        // f32 · (2·13 + 10 + 7·128) = 3728 bytes
        assert_eq!(Quad::SCRATCH_BYTES, 3728);
        assert_eq!(Quad::STATE_DIM, 12);
        assert_eq!(Quad::SHAPE, NetworkShape::paper(12));
    }

    /// The network of the property tests: f32 on the weights of `seed`, and the same
    /// weights widened to f64.
    fn prop_network(seed: u64) -> (Vec<f32>, Vec<f64>) {
        type Net = ValueNetwork<'static, f32, 4, 5, 3, 2>;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let p32: Vec<f32> = random_params(&Net::SHAPE, &mut rng)
            .into_iter()
            .map(|x| x as f32)
            .collect();
        let p64 = p32.iter().map(|&x| f64::from(x)).collect();
        (p32, p64)
    }

    /// A time or state coordinate: mostly moderate and finite, sometimes any f32 (NaN,
    /// ±∞, huge, subnormal).
    fn coordinate() -> impl Strategy<Value = f32> {
        prop_oneof![8 => -10.0f32..10.0, 1 => prop::num::f32::ANY]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        /// Moderate finite inputs of the right lengths (every case): evaluation
        /// succeeds, `value`, `gradient` and `value_gradient` agree, and the f32 value
        /// and gradient agree with the f64 network on the same weights.
        #[test]
        fn moderate_inputs_evaluate_and_agree(
            t in -10.0f32..10.0,
            z in prop::collection::vec(-10.0f32..10.0, 3),
            seed in 0u64..1000,
        ) {
            let (p32, p64) = prop_network(seed);
            let net = ValueNetwork::<f32, 4, 5, 3, 2>::new(&p32).unwrap();
            let net64 = ValueNetwork::<f64, 4, 5, 3, 2>::new(&p64).unwrap();
            let v = net.value(t, &z);
            prop_assert!(v.is_ok(), "value: {v:?}");
            let mut g = [0.0f32; 3];
            let r = net.value_gradient(t, &z, &mut g);
            prop_assert!(r.is_ok(), "value_gradient: {r:?}");
            let (v, r) = (v.unwrap(), r.unwrap());
            let mut g2 = [0.0f32; 3];
            let dt = net.gradient(t, &z, &mut g2);
            prop_assert_eq!(dt, Ok(r.time_derivative));
            prop_assert_eq!(g2, g);
            let z64: Vec<f64> = z.iter().map(|&x| f64::from(x)).collect();
            let mut g64 = [0.0f64; 3];
            let r64 = net64.value_gradient(f64::from(t), &z64, &mut g64).unwrap();
            let close = |a: f32, b: f64, scale: f64| (f64::from(a) - b).abs() <= 1e-4 * scale;
            prop_assert!(close(v, r64.value, r64.value.abs().max(1.0)), "{v} vs {}", r64.value);
            let scale = g64.iter().fold(r64.time_derivative.abs().max(1.0), |m, x| m.max(x.abs()));
            prop_assert!(close(r.time_derivative, r64.time_derivative, scale));
            for (a, b) in g.iter().zip(&g64) {
                prop_assert!(close(*a, *b, scale), "gradient {a} vs {b}");
            }
        }

        /// Whatever the input (mostly valid lengths and moderate values, sometimes
        /// wrong lengths, NaN, ±∞, huge or subnormal values), evaluation returns a
        /// value or an error, never panics, says Ok exactly when the lengths are right
        /// and the input finite (and the result representable), and then gives a
        /// finite result.
        #[test]
        fn evaluation_never_panics(
            t in coordinate(),
            z in prop_oneof![
                8 => prop::collection::vec(coordinate(), 3),
                1 => prop::collection::vec(coordinate(), 0..6),
            ],
            glen in prop_oneof![8 => Just(3usize), 1 => 0usize..6],
            seed in 0u64..1000,
        ) {
            let (p, _) = prop_network(seed);
            let net = ValueNetwork::<f32, 4, 5, 3, 2>::new(&p).unwrap();
            let valid = z.len() == 3 && t.is_finite() && z.iter().all(|x| x.is_finite());
            let moderate = valid && t.abs() < 10.0 && z.iter().all(|x| x.abs() < 10.0);
            let v = net.value(t, &z);
            if let Ok(v) = v {
                prop_assert!(v.is_finite());
            }
            prop_assert!(valid || v.is_err(), "Ok for z {z:?}, t {t}");
            prop_assert!(!moderate || v.is_ok(), "{v:?} for z {z:?}, t {t}");
            let mut g = vec![0.0f32; glen];
            let r = net.value_gradient(t, &z, &mut g);
            if let Ok(r) = r {
                prop_assert!(r.value.is_finite() && r.time_derivative.is_finite());
                prop_assert!(g.iter().all(|x| x.is_finite()));
            }
            prop_assert!(valid && glen == 3 || r.is_err());
            prop_assert!(!(moderate && glen == 3) || r.is_ok(), "{r:?}");
            let dt = net.gradient(t, &z, &mut g);
            if let Ok(dt) = dt {
                prop_assert!(dt.is_finite());
                prop_assert!(g.iter().all(|x| x.is_finite()));
            }
            prop_assert!(valid && glen == 3 || dt.is_err());
        }

        /// Shapes from untrusted blobs: no combination of dimensions panics.
        #[test]
        fn shape_queries_never_panic(
            d in prop_oneof![0usize..20, any::<usize>()],
            w in prop_oneof![0usize..300, any::<usize>()],
            nth in prop_oneof![0usize..10, any::<usize>()],
            r in prop_oneof![0usize..20, any::<usize>()],
        ) {
            let shape = NetworkShape { input_dim: d, width: w, depth: nth, rank: r };
            let count = shape.param_count();
            match shape.validate() {
                // A valid shape may have billions of layers (1 wide): walking them all
                // would take minutes, so the sum is checked where it is cheap.
                Ok(()) if nth <= 1 << 12 => {
                    let total: usize = shape.tensors().unwrap().map(|t| t.len()).sum();
                    prop_assert_eq!(Some(total), count);
                }
                Ok(()) => prop_assert!(shape.tensors().is_ok() && count.is_some()),
                Err(e) => {
                    prop_assert_eq!(e, NetworkError::InvalidShape);
                    prop_assert!(shape.tensors().is_err());
                }
            }
            // Every tensor's place, in constant time, as the walk gives it.
            let walked: Vec<TensorInfo> = match shape.tensors() {
                Ok(t) if nth <= 1 << 12 => t.collect(),
                _ => Vec::new(),
            };
            for info in &walked {
                prop_assert_eq!(shape.tensor(info.name), Some(*info));
            }
            let a = shape.tensor(Tensor::A);
            prop_assert_eq!(a.is_some(), shape.validate().is_ok());
            prop_assert!(shape.tensor(Tensor::K(nth)).is_none());
        }
    }

    // ---------------------------------------------------------------------------------------
    // Activation
    // ---------------------------------------------------------------------------------------

    #[test]
    fn activation_is_stable_for_large_arguments() {
        for x in [20.0f64, 50.0, 100.0, 710.0, 1e3, 1e4, 1e300] {
            for s in [x, -x] {
                let y = log_cosh_activation(s);
                assert!(y.is_finite());
                assert_eq!(y, x, "σ({s}) = {y}");
                assert_eq!(log_cosh_derivative(s), s.signum());
                let s2 = log_cosh_second_derivative(s);
                assert!((0.0..1e-16).contains(&s2), "σ''({s}) = {s2}");
            }
        }
        for x in [10.0f32, 50.0, 100.0, 1e3, 1e4, 1e30] {
            for s in [x, -x] {
                let y = log_cosh_activation(s);
                assert!(y.is_finite());
                assert_eq!(y, x, "σ({s}) = {y}");
                assert_eq!(log_cosh_derivative(s), s.signum());
            }
        }
        // Where ln cosh itself overflows in f64, σ is still |x|.
        assert!(711.0f64.cosh().is_infinite());
        assert_eq!(log_cosh_activation(711.0f64), 711.0);
    }

    #[test]
    fn activation_matches_log_cosh_for_moderate_arguments() {
        let ln2 = std::f64::consts::LN_2;
        let mut x = -8.0f64;
        while x <= 8.0 {
            let expected = x.cosh().ln() + ln2;
            let got = log_cosh_activation(x);
            assert!(
                (got - expected).abs() <= 4.0 * f64::EPSILON * expected,
                "x = {x}"
            );
            let got32 = log_cosh_activation(x as f32) as f64;
            let expected32 = (x as f32 as f64).cosh().ln() + ln2;
            assert!((got32 - expected32).abs() <= 4.0 * f32::EPSILON as f64 * expected32);
            x += 0.0625 + 1e-3;
        }
        assert_eq!(log_cosh_activation(0.0f64), ln2);
        assert!(log_cosh_activation(f64::NAN).is_nan());
        assert!(log_cosh_derivative(f64::NAN).is_nan());
        assert!(log_cosh_derivative(f32::NAN).is_nan());
        assert!(log_cosh_second_derivative(f64::NAN).is_nan());
        let (a, b) = log_cosh_with_derivative(f64::NAN);
        assert!(a.is_nan() && b.is_nan());
    }

    #[test]
    fn derivatives_of_the_activation() {
        let mut rng = ChaCha8Rng::seed_from_u64(40);
        for _ in 0..2000 {
            let x: f64 = rng.random_range(-12.0..12.0);
            // σ' = tanh, to a few ulps, on both branches of its evaluation.
            let d = log_cosh_derivative(x);
            assert!((d - x.tanh()).abs() <= 4.0 * f64::EPSILON * x.tanh().abs().max(1e-300));
            let x32 = x as f32;
            let d32 = log_cosh_derivative(x32);
            assert!((d32 - x32.tanh()).abs() <= 4.0 * f32::EPSILON * x32.tanh().abs());
            // σ'' = 1 − tanh².
            let s2 = log_cosh_second_derivative(x);
            assert!((s2 - (1.0 - x.tanh().powi(2))).abs() <= 1e-14);
            // The fused form is bit-identical to the separate functions.
            assert_eq!(
                log_cosh_with_derivative(x),
                (log_cosh_activation(x), log_cosh_derivative(x))
            );
            assert_eq!(
                log_cosh_with_derivative(x32),
                (log_cosh_activation(x32), log_cosh_derivative(x32))
            );
            // And they are derivatives of each other.
            if x.abs() < 10.0 {
                let fd1 = derivative(log_cosh_activation, x);
                assert!((fd1 - d).abs() <= 1e-9, "σ'({x})");
                let fd2 = derivative(log_cosh_derivative, x);
                assert!((fd2 - s2).abs() <= 1e-8, "σ''({x})");
            }
        }
        // Tiny arguments: tanh x ≈ x with full relative accuracy (no cancellation).
        for x in [1e-3f64, 1e-8, 1e-20, 1e-300] {
            let t = x.tanh();
            assert!((log_cosh_derivative(x) - t).abs() <= 2.0 * f64::EPSILON * t);
            assert!((log_cosh_derivative(-x) + t).abs() <= 2.0 * f64::EPSILON * t);
            let (x32, t32) = (x as f32, (x as f32).tanh());
            assert!((log_cosh_derivative(x32) - t32).abs() <= 2.0 * f32::EPSILON * t32);
        }
        // sech² keeps relative accuracy where 1 − tanh² is 0.
        let x = 30.0f64;
        let expected = 4.0 * (-2.0 * x).exp();
        assert!((log_cosh_second_derivative(x) - expected).abs() <= 1e-12 * expected);
    }

    /// The f32 activation (a rational evaluation, not libm: see `log_cosh_with_derivative`)
    /// over a dense sample of all f32 in [0, 10] (every 61st representable value, about
    /// 18 million, and their negatives), in ulps of the f64 reference rounded to f32.
    /// Measured maxima: σ 2.9 ulps, tanh 4.5 ulps (near |x| = 0.06); the bounds leave a
    /// little room. Also: exact oddness/evenness, signed zeros, saturation.
    #[test]
    fn f32_activation_error_in_ulps() {
        fn ulp(v: f64) -> f64 {
            let f = (v as f32).abs();
            f64::from(f32::from_bits(f.to_bits() + 1)) - f64::from(f)
        }
        let (mut worst_sigma, mut worst_tanh) = (0.0f64, 0.0f64);
        let end = 10.0f32.to_bits();
        let mut bits = 0u32;
        while bits <= end {
            let x = f32::from_bits(bits);
            let (s, t) = log_cosh_with_derivative(x);
            let xd = f64::from(x);
            let s_ref = xd.cosh().ln() + std::f64::consts::LN_2;
            let t_ref = xd.tanh();
            worst_sigma = worst_sigma.max((f64::from(s) - s_ref).abs() / ulp(s_ref));
            if t_ref != 0.0 {
                worst_tanh = worst_tanh.max((f64::from(t) - t_ref).abs() / ulp(t_ref));
            }
            let (sn, tn) = log_cosh_with_derivative(-x);
            assert_eq!(sn.to_bits(), s.to_bits(), "σ even at {x}");
            assert_eq!(tn.to_bits(), (-t).to_bits(), "tanh odd at {x}");
            bits += 61;
        }
        assert!(worst_sigma <= 3.5, "σ: {worst_sigma} ulps");
        assert!(worst_tanh <= 5.0, "tanh: {worst_tanh} ulps");
        // tanh(±0) = ±0, σ(0) = ln 2 rounded.
        assert_eq!(log_cosh_derivative(0.0f32).to_bits(), 0.0f32.to_bits());
        assert_eq!(log_cosh_derivative(-0.0f32).to_bits(), (-0.0f32).to_bits());
        assert_eq!(log_cosh_derivative(-0.0f64).to_bits(), (-0.0f64).to_bits());
        assert_eq!(log_cosh_activation(0.0f32), std::f32::consts::LN_2);
        // Saturation: exactly |x| and ±1 from 9.5 on, and already at the first f32 whose
        // tanh rounds to 1.
        for x in [9.02f32, 9.5, 9.6, 20.0, 1e10, f32::MAX, f32::INFINITY] {
            assert_eq!(log_cosh_with_derivative(x), (x, 1.0));
            assert_eq!(log_cosh_with_derivative(-x), (x, -1.0));
        }
        let (a, b) = log_cosh_with_derivative(f32::NAN);
        assert!(a.is_nan() && b.is_nan());
    }

    /// The self-check the firmware runs at start-up: on the host it checks the portable
    /// kernels against the plain-loop reference, bit for bit (the ARM assembly is checked
    /// the same way under QEMU, at the start of every PIL run and by
    /// scripts/perf/kernel-harness).
    #[test]
    fn kernel_self_check_passes() {
        assert_eq!(controller_core::value_net::check_f32_kernels(), Ok(()));
    }

    /// The same for the binary16-weight kernels (portable with the `half` conversion on
    /// the host; the VCVTB/VCVTT assembly on the firmware, at the start of every PIL run).
    #[test]
    fn f16_kernel_self_check_passes() {
        assert_eq!(controller_core::value_net::check_f16_kernels(), Ok(()));
    }

    /// The same for the int8 kernels (portable integer loops on the host; the SXTB16 +
    /// SMLAD assembly on the firmware, at the start of every PIL run).
    #[test]
    fn i8_kernel_self_check_passes() {
        assert_eq!(controller_core::value_net::check_i8_kernels(), Ok(()));
    }
}

/// The run-time-shaped network against the const-generic one, value and gradient, for
/// several shapes (the host tools use the former, the firmware the latter).
mod runtime_network {
    use controller_core::value_net::{NetworkShape, RuntimeValueNetwork, ValueNetwork};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn check<const D: usize, const W: usize, const NTH: usize, const R: usize>(seed: u64) {
        let shape = NetworkShape {
            input_dim: D,
            width: W,
            depth: NTH,
            rank: R,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let params: Vec<f64> = (0..shape.param_count().unwrap())
            .map(|_| rng.random_range(-0.5..0.5))
            .collect();
        let fixed = ValueNetwork::<f64, D, W, NTH, R>::new(&params).unwrap();
        let runtime = RuntimeValueNetwork::new(shape, &params).unwrap();
        let mut scratch = vec![0.0; RuntimeValueNetwork::<f64>::scratch_len(&shape)];
        for _ in 0..20 {
            let z: Vec<f64> = (0..D - 1).map(|_| rng.random_range(-2.0..2.0)).collect();
            let t = rng.random_range(0.0..5.0);
            let mut g1 = vec![0.0; D - 1];
            let mut g2 = vec![0.0; D - 1];
            let v1 = fixed.value_gradient(t, &z, &mut g1).unwrap();
            let v2 = runtime
                .value_gradient(t, &z, &mut g2, &mut scratch)
                .unwrap();
            let v3 = runtime.value(t, &z, &mut scratch).unwrap();
            assert!((v1.value - v2.value).abs() <= 1e-12 * v1.value.abs().max(1.0));
            assert!((v1.value - v3).abs() <= 1e-12 * v1.value.abs().max(1.0));
            assert!(
                (v1.time_derivative - v2.time_derivative).abs()
                    <= 1e-12 * v1.time_derivative.abs().max(1.0)
            );
            for (a, b) in g1.iter().zip(&g2) {
                assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0), "{a} vs {b}");
            }
        }
        // Wrong lengths are errors.
        assert!(RuntimeValueNetwork::new(shape, &params[1..]).is_err());
        let mut g = vec![0.0; D];
        assert!(runtime
            .value_gradient(0.0, &vec![0.0; D - 1], &mut g, &mut scratch)
            .is_err());
        assert!(runtime
            .value_gradient(0.0, &vec![0.0; D - 1], &mut g[1..], &mut scratch[1..])
            .is_err());
        assert!(runtime
            .value_gradient(f64::NAN, &vec![0.0; D - 1], &mut g[1..], &mut scratch)
            .is_err());
    }

    #[test]
    fn runtime_network_matches_the_fixed_one() {
        check::<13, 8, 4, 4>(1);
        check::<5, 6, 1, 2>(2);
        check::<9, 16, 2, 9>(3);
        check::<21, 12, 3, 10>(4);
    }
}
