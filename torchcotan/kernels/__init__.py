"""Kernels: per-simplex quantities, edge topology and pattern assembly, one module per backend.

``torchcotan._backend.select(tensor)`` returns the backend module that runs on a tensor; every
backend module implements this interface (all tensors in, tensors out, no autograd):

==========================================================  ====================================
function                                                    returns
==========================================================  ====================================
``supports(t)``                                             whether it runs on this tensor
``started()``                                               whether fork-unsafe state is up
``edge_weights(verts, simplices, pair_edge, E, tol)``       (B, E) cotan weights on the edges
``edge_weights_backward(verts, simplices, pair_edge,        (B, V, m) gradient for wbar (B, E)
tol, wbar)``
``volumes(verts, simplices, tol)``                          (B, S) n-volumes
``volumes_backward(verts, simplices, tol, volbar)``         (B, V, m), the note's eq. (1)
``intrinsic(sq, n, tol)``                                   pair weights (B, S, P), volumes
                                                            (B, S), status (B, S) int8
                                                            (0 valid, 1 degenerate, 2 not
                                                            realisable)
``intrinsic_backward(sq, n, tol, wbar)``                    (B, S, P) gradient for wbar
``unique_edges(simplices, V)``                              edges (E, 2), pair_edge (S, P),
                                                            edge_ptr (V + 1), int64 on the CPU
``row_layout(edges, edge_ptr, V)``                          ``RowLayout`` of the CSR pattern
``assemble(layout, edges, off, diag, sign)``                (B, nnz) coalesced values
``csr_matmul(layout, values, X)``                           (V, C) = A X
``csr_matmul_multi(layout, values, X)``                     (V, d, C): ``[:, k] = A_k X`` for
                                                            values (d, nnz), one pass
``csr_matmul_multi_t(layout, tpos, values, G)``             (V, C) = sum_k A_k^T G[:, k], G
                                                            (V, d, C), ``tpos`` the transpose
                                                            positions
``csr_sampled_dots(layout, G, X)``                          (d, nnz): G[i, k] . X[j] per entry
``vertex_gradient(verts, simplices, pair_edge, frames,      (d, nnz) values of the vertex
scale, layout, tol)``                                       gradient operator on the layout's
                                                            pattern, verts (V, m)
                                                            (``functional.gradients``)
``surface_normal_sums(verts, faces, sign)``                 (V, 3) sums of the faces' normals
                                                            (sign times (x_b - x_a) x (x_c -
                                                            x_a)) and (V,) of their norms,
                                                            over each vertex's faces
``consistently_wound(faces, pair_edge, E)``                 whether every edge has at most two
                                                            faces, traversed in opposite
                                                            directions where two
``tangent_frames(normals, used)``                           (V, 2, 3) tangent frames of unit
                                                            normals (``vertex_frames``)
``relu_dropout_bits_(h, words)``                            h, in place: ReLU, then 0 where
                                                            bit i % 64 of words[i // 64] is
                                                            clear (h contiguous, words int64)
``dot_tanh(a, b)``                                          (V, C): tanh(sum_k a[:, k] b[:, k]),
                                                            a, b (V, d, C)
``dot_tanh_grad(df, f, b)``                                 (V, d, C): b (df (1 - f^2)), the
                                                            gradient for a
``dot_tanh_grad_add_(dg, df, f, b)``                        dg += b (df (1 - f^2)), in place
                                                            (dg (V, d, C) contiguous)
==========================================================  ====================================

and the constants ``TAKES`` (what it supports, for error messages) and ``FORK_SAFE``. Shapes:
verts (B, V, m) contiguous, simplices (S, n + 1) int64, pair_edge (S, n(n+1)/2) mapping each local
pair to its edge (E for a repeated vertex, dropped), sq (B, S, P). Degenerate simplices (relative
volume at or below ``tol``, see ``edges.degeneracy_tol``) give zeros, never NaN. Local work is
float64; outputs take the input dtype. Backends: ``numba_cpu`` (fused CPU loops) and
``torch_ops`` (batched torch ops, any device); the autograd Functions are in ``autograd``.
"""
