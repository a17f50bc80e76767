use super::*;

/// A regular grid mesh of `nx × ny` vertices over `[0, w] × [0, h]` (z = 0), plus an offset.
pub(crate) fn grid(nx: usize, ny: usize, w: f64, h: f64, off: V3) -> Mesh {
    let mut m = Mesh::default();
    for j in 0..ny {
        for i in 0..nx {
            m.positions.push(
                V3::new(
                    w * i as f64 / (nx - 1) as f64,
                    h * j as f64 / (ny - 1) as f64,
                    0.0,
                ) + off,
            );
        }
    }
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let a = (j * nx + i) as u32;
            let b = a + 1;
            let c = a + nx as u32;
            let d = c + 1;
            m.triangles.push([a, b, d]);
            m.triangles.push([a, d, c]);
        }
    }
    m
}

fn merge(a: &Mesh, b: &Mesh) -> Mesh {
    let mut m = a.clone();
    let o = a.positions.len() as u32;
    m.positions.extend(b.positions.iter().copied());
    m.triangles
        .extend(b.triangles.iter().map(|t| [t[0] + o, t[1] + o, t[2] + o]));
    m
}

#[test]
fn nodes_are_spaced_and_cover_the_mesh() {
    let m = grid(41, 41, 1.0, 1.0, V3::zeros());
    let g = build_deform_graph(&m, 0.1, 8, 4).unwrap();
    assert!(
        g.nodes.len() > 40 && g.nodes.len() < 200,
        "{}",
        g.nodes.len()
    );
    for a in 0..g.nodes.len() {
        for b in 0..a {
            assert!((g.nodes[a] - g.nodes[b]).norm() > 0.1);
        }
    }
    // Every vertex within σ of a node (greedy covering), every vertex weighted, weights sum to 1.
    for (v, p) in m.positions.iter().enumerate() {
        assert!(g.nodes.iter().any(|n| (n - p).norm() <= 0.1 + 1e-12));
        let w = &g.vertex_weights[v];
        assert!(!w.is_empty() && w.len() <= 4);
        assert!((w.iter().map(|x| x.1).sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(w.windows(2).all(|p| p[0].1 >= p[1].1));
    }
    // Every node has 8 neighbours with weights exp(-d²/2σ²) ≤ 1 of a geodesic (≥ Euclidean) distance.
    for (k, e) in g.edges.iter().enumerate() {
        assert_eq!(e.len(), 8);
        for &(o, w) in e {
            let de = (g.nodes[k] - g.nodes[o as usize]).norm();
            assert!(w <= (-(de * de) / (2.0 * 0.01)).exp() + 1e-12);
        }
    }
    assert_eq!(g.node_vertex.len(), g.nodes.len());
}

#[test]
fn geodesic_edges_do_not_jump_across_a_gap() {
    // Two parallel strips 0.05 apart (closer than σ) but not connected: geodesic neighbours stay on the strip.
    let a = grid(60, 4, 1.0, 0.03, V3::zeros());
    let b = grid(60, 4, 1.0, 0.03, V3::new(0.0, 0.0, 0.05));
    let m = merge(&a, &b);
    let g = build_deform_graph(&m, 0.04, 8, 4).unwrap();
    let side = |k: usize| g.node_vertex[k] as usize >= a.positions.len();
    for (k, e) in g.edges.iter().enumerate() {
        assert!(e.len() >= 2);
        assert!(e.iter().all(|&(o, _)| side(o as usize) == side(k)));
    }
    for (v, w) in g.vertex_weights.iter().enumerate() {
        let vs = v >= a.positions.len();
        assert!(w.iter().all(|&(k, _)| side(k as usize) == vs));
    }
}

#[test]
fn small_components_fall_back_to_euclidean_neighbours() {
    let big = grid(30, 30, 1.0, 1.0, V3::zeros());
    // A lone triangle and a lone vertex far from the big sheet.
    let mut m = big.clone();
    let o = m.positions.len() as u32;
    m.positions.extend([
        V3::new(2.0, 0.0, 0.0),
        V3::new(2.01, 0.0, 0.0),
        V3::new(2.0, 0.01, 0.0),
        V3::new(0.5, 0.5, 0.5),
    ]);
    m.triangles.push([o, o + 1, o + 2]);
    let g = build_deform_graph(&m, 0.1, 8, 4).unwrap();
    assert!(g.edges.iter().all(|e| e.len() >= 2));
    assert!(g.vertex_weights.iter().all(|w| !w.is_empty()));
    let lone = g
        .node_vertex
        .iter()
        .position(|&v| v == o + 3)
        .expect("the isolated vertex is a node");
    assert_eq!(g.edges[lone].len(), 8);
    assert!(g.edges[lone].iter().all(|&(_, w)| w > 0.0));
}

#[test]
fn islands_are_linked_to_their_surroundings() {
    // A big sheet and two small patches beside it: three components, joined by the links both ways.
    let big = grid(30, 30, 1.0, 1.0, V3::zeros());
    let p1 = grid(5, 5, 0.15, 0.15, V3::new(1.1, 0.2, 0.0));
    let p2 = grid(5, 5, 0.15, 0.15, V3::new(0.2, 1.1, 0.0));
    let m = merge(&merge(&big, &p1), &p2);
    let mut g = build_deform_graph(&m, 0.05, 8, 4).unwrap();
    let side = |g: &DeformGraph, k: usize| {
        let v = g.node_vertex[k] as usize;
        usize::from(v >= big.positions.len())
            + usize::from(v >= big.positions.len() + p1.positions.len())
    };
    // Without links no edge crosses between the parts.
    for (k, e) in g.edges.iter().enumerate() {
        assert!(e.iter().all(|&(o, _)| side(&g, o as usize) == side(&g, k)));
    }
    let before = g.clone();
    link_islands(&mut g, 0).unwrap();
    assert_eq!(g, before);
    link_islands(&mut g, 2).unwrap();
    // The edges stay as they were; every patch node now has exactly 2 links to the sheet (the nearest outside
    // nodes), mirrored on the sheet, and no link stays within a part.
    assert_eq!(g.edges, before.edges);
    let mut crossing = 0;
    for (k, e) in g.links.iter().enumerate() {
        for &(o, w) in e {
            let (sk, so) = (side(&g, k), side(&g, o as usize));
            assert_ne!(sk, so);
            crossing += 1;
            assert!(
                g.links[o as usize].iter().any(|&(x, _)| x as usize == k),
                "links go both ways"
            );
            let d = (g.nodes[k] - g.nodes[o as usize]).norm();
            assert!((w - (-(d * d) / (2.0 * 0.05 * 0.05)).exp().max(1e-2)).abs() < 1e-12);
        }
        if side(&g, k) != 0 {
            let out = e
                .iter()
                .filter(|&&(o, _)| side(&g, o as usize) == 0)
                .count();
            assert_eq!(out, 2, "patch node {k}");
        }
    }
    assert!(crossing > 0);
    // Connected now, and linking again adds nothing.
    let after = g.clone();
    link_islands(&mut g, 2).unwrap();
    assert_eq!(g, after);
}

#[test]
fn bad_input_is_an_error() {
    assert!(build_deform_graph(&Mesh::default(), 0.05, 8, 4).is_err());
    let mut m = grid(3, 3, 1.0, 1.0, V3::zeros());
    assert!(build_deform_graph(&m, 0.0, 8, 4).is_err());
    m.positions[1].x = f64::NAN;
    assert!(build_deform_graph(&m, 0.05, 8, 4).is_err());
    let mut m = grid(3, 3, 1.0, 1.0, V3::zeros());
    m.triangles.push([0, 1, 99]);
    assert!(build_deform_graph(&m, 0.05, 8, 4).is_err());
}

#[test]
fn adapter_cooks() {
    use std::collections::BTreeMap;
    let m = grid(10, 10, 1.0, 1.0, V3::zeros());
    let ctx = CookCtx::standalone("g", Default::default());
    let mut vals = BTreeMap::new();
    vals.insert("mesh".to_string(), t4d_runtime::Value::encode(m).unwrap().0);
    assert!(DeformGraphBuild
        .cook(&ctx, &Inputs::from_values(vals))
        .is_ok());
}
