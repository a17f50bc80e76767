//! Diagnostic (ignored): the connected components of the embedded deformation graph of a capture (issue 12).
//! A component with no edge to the rest is held by nothing but its own data: while it is hidden, nothing moves it.
//!
//!   SETS='render.azimuth_deg=300;render.elevation_deg=30' \
//!   cargo test --release -p t4d-tests --test graph_diag -- --ignored --nocapture

use t4d_nodes::types::{DeformGraph, Mesh};

#[test]
#[ignore]
fn deform_graph_components() {
    let (g, ev) = t4d_tests::diag_graph("graphs/eval.ron");
    let r = ev
        .evaluate(&g, &["graph".to_string(), "backproject".to_string()])
        .unwrap_or_else(|e| panic!("{e}"));
    let dg = r
        .output("graph", "graph")
        .and_then(|v| v.get::<DeformGraph>())
        .cloned()
        .unwrap();
    let mesh = r
        .output("backproject", "mesh")
        .and_then(|v| v.get::<Mesh>())
        .cloned()
        .unwrap();
    let n = dg.nodes.len();
    let mut adj = vec![Vec::new(); n];
    for (k, e) in dg.edges.iter().enumerate() {
        for &(m, _) in e {
            adj[k].push(m);
            adj[m as usize].push(k as u32);
        }
    }
    let (comp, count) = t4d_nodes::skeleton::graph_components(&adj);
    let mut sizes = vec![0usize; count];
    let mut verts = vec![0usize; count];
    for c in &comp {
        sizes[*c as usize] += 1;
    }
    for w in &dg.vertex_weights {
        if let Some(&(k, _)) = w.first() {
            verts[comp[k as usize] as usize] += 1;
        }
    }
    let mut order: Vec<usize> = (0..count).collect();
    order.sort_by_key(|&c| std::cmp::Reverse(sizes[c]));
    println!(
        "{} vertices, {} nodes, {} components of the node graph",
        mesh.positions.len(),
        n,
        count
    );
    for c in order {
        println!("  component {c}: {} nodes, {} vertices", sizes[c], verts[c]);
    }
}
