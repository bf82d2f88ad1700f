/* The replay's chain kernel (docs/replay.md): energy, gradient, the Hessian's generators
 * and its O(n) LDL^T factorisation, solve, product and smallest eigenvalue.
 *
 * The chain is the one of mcr_opt/model.py: joint i turns by Rx(qx) Ry(qy) Rz(qz),
 * R_i = R_(i-1) J_i, world axes w_e of the 3n elementary joints, M_e the world moments
 * distal to joint e (its own link included), tau_e = w_e . (M_e x B),
 * U = 1/2 sum k q^2 - sum_i (R_i m_i) . B, g = k q - tau, and for f <= e
 * H_ef = a_e . b_f (+ k_e on the diagonal) with
 *   a_e = (wm B + MB w - wb M, -wm),  b_f = (w_f, w_f . B),
 *   wm = w_e . M_e, wb = w_e . B, MB = M_e . B.
 *
 * LDL^T of H - mu I (L unit lower, L_ef = a_e . c_f for f < e), over the joints from the
 * base with a symmetric 4x4 P (zero at the start):
 *   u_e = b_e - P a_e,  D_e = d_e - mu - a_e . P a_e,  c_e = u_e / D_e,  P += u_e u_e^T / D_e,
 * d_e = k_e + a_e . b_e. Solve H x = g: y_e = g_e - a_e . s (s += c_e y_e, from the base),
 * then x_e = y_e / D_e - c_e . t (t += a_e x_e, from the tip).
 *
 * Gravity (docs/conventions.md, "Gravity"): the *_r functions also take a second field, a
 * load W [N/m] with body "moments" ng (mcr_opt/model.py, gravity_moments), the energy
 * - sum_i (R_i ng_i) . W; the generators then have rank R = 5 (the two fields share the
 * axes): a_e gains (wn W + NW w - ww N) in its first three components and -wn as its
 * fifth, b_f gains w_f . W. Every recursion below runs over R components (4 or 5), the
 * rank a compile-time constant in each specialised copy (R4 / R5 dispatch).
 *
 * Plain C99, IEEE arithmetic (no fast-math), no allocation but one scratch block per call.
 */
#include <float.h>
#include <math.h>
#include <stdlib.h>

/* buffer layout for ne = 3n joints and rank R: U, g[ne], a[R ne], b[R ne], d[ne], c[R ne], D[ne] */
#define OFF_G(ne) 1
#define OFF_A(ne) (1 + (ne))
#define OFF_B(ne) (1 + 5 * (ne))
#define OFF_DIAG(ne) (1 + 9 * (ne))
#define OFF_C(ne) (1 + 10 * (ne))
#define OFF_PIV(ne) (1 + 14 * (ne))
#define BUF_LEN(ne) (1 + 15 * (ne))
#define OFF_BR(ne, R) (1 + (1 + (R)) * (ne))
#define OFF_DIAGR(ne, R) (1 + (1 + 2 * (R)) * (ne))
#define OFF_CR(ne, R) (1 + (2 + 2 * (R)) * (ne))
#define OFF_PIVR(ne, R) (1 + (2 + 3 * (R)) * (ne))
#define BUF_LENR(ne, R) (1 + (3 + 3 * (R)) * (ne))
#define MAX_RANK 5

#if defined(__GNUC__)
#define INLINE static inline __attribute__((always_inline))
#else
#define INLINE static inline
#endif

int buffer_length(int ne) { return BUF_LEN(ne); }
int buffer_length_r(int ne, int R) { return BUF_LENR(ne, R); }

/* J = Rx(qa) Ry(qb) Rz(qc) (row-major 3x3) and the local axes Rx e_y, Rx Ry e_z */
static void joint(const double *q, double *J, double *ay, double *az) {
    double ca = cos(q[0]), sa = sin(q[0]), cb = cos(q[1]), sb = sin(q[1]);
    double cc = cos(q[2]), sc = sin(q[2]);
    /* P = Rx Ry: rows (cb, 0, sb), (sa sb, ca, -sa cb), (-ca sb, sa, ca cb) */
    double p0[3] = {cb, sa * sb, -ca * sb}, p1[3] = {0.0, ca, sa}, p2[3] = {sb, -sa * cb, ca * cb};
    for (int r = 0; r < 3; r++) {
        J[3 * r + 0] = p0[r] * cc + p1[r] * sc;
        J[3 * r + 1] = p1[r] * cc - p0[r] * sc;
        J[3 * r + 2] = p2[r];
        ay[r] = p1[r];
        az[r] = p2[r];
    }
}

static void matmul3(const double *A, const double *B, double *C) {
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            C[3 * r + c] = A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c];
}

static void matvec3(const double *A, const double *x, double *y) {
    for (int r = 0; r < 3; r++) y[r] = A[3 * r] * x[0] + A[3 * r + 1] * x[1] + A[3 * r + 2] * x[2];
}

/* U of the chain (n links); ng, W: the gravity term, or NULL */
double chain_energy_r(int n, const double *q, const double *k, const double *m, const double *B,
                      const double *ng, const double *W) {
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, J[9], Rn[9], ay[3], az[3], mw[3];
    double elastic = 0.0, magnetic = 0.0, weight = 0.0;
    for (int i = 0; i < n; i++) {
        joint(q + 3 * i, J, ay, az);
        matmul3(R, J, Rn);
        for (int j = 0; j < 9; j++) R[j] = Rn[j];
        matvec3(R, m + 3 * i, mw);
        magnetic += mw[0] * B[0] + mw[1] * B[1] + mw[2] * B[2];
        if (ng) {
            matvec3(R, ng + 3 * i, mw);
            weight += mw[0] * W[0] + mw[1] * W[1] + mw[2] * W[2];
        }
        for (int a = 0; a < 3; a++) elastic += k[3 * i + a] * q[3 * i + a] * q[3 * i + a];
    }
    return ng ? 0.5 * elastic - magnetic - weight : 0.5 * elastic - magnetic;
}

double chain_energy(int n, const double *q, const double *k, const double *m, const double *B) {
    return chain_energy_r(n, q, k, m, B, NULL, NULL);
}

/* origin and link ends (n+1 points, 3 each) for link lengths len[n] */
void chain_points(int n, const double *q, const double *len, double *pts) {
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, J[9], Rn[9], ay[3], az[3];
    pts[0] = pts[1] = pts[2] = 0.0;
    for (int i = 0; i < n; i++) {
        joint(q + 3 * i, J, ay, az);
        matmul3(R, J, Rn);
        for (int j = 0; j < 9; j++) R[j] = Rn[j];
        for (int a = 0; a < 3; a++) pts[3 * (i + 1) + a] = pts[3 * i + a] + R[3 * a + 2] * len[i];
    }
}

/* LDL^T of H - mu I from the generators (rank R): c[R ne], D[ne]; returns the number of
 * pivots that are not positive. A pivot smaller than pivmin in magnitude is taken as -pivmin
 * (it counts as negative, and the recursion stays finite): the usual guard of an inertia count. */
INLINE int ldl_factor_g(int ne, int R, const double *a, const double *b, const double *d, double mu,
                        double pivmin, double *c, double *D) {
    double P[MAX_RANK * MAX_RANK] = {0};
    int neg = 0;
    for (int e = 0; e < ne; e++) {
        const double *ae = a + R * e, *be = b + R * e;
        double u[MAX_RANK], Pa[MAX_RANK];
        for (int r = 0; r < R; r++) {
            double acc = P[R * r] * ae[0];
            for (int s = 1; s < R; s++) acc += P[R * r + s] * ae[s];
            Pa[r] = acc;
        }
        double aPa = ae[0] * Pa[0];
        for (int r = 1; r < R; r++) aPa += ae[r] * Pa[r];
        double piv = d[e] - mu - aPa;
        if (!(fabs(piv) >= pivmin)) piv = -pivmin; /* also catches NaN */
        if (!(piv > 0.0)) neg++;
        D[e] = piv;
        for (int r = 0; r < R; r++) {
            u[r] = be[r] - Pa[r];
            c[R * e + r] = u[r] / piv;
        }
        for (int r = 0; r < R; r++)
            for (int s = 0; s < R; s++) P[R * r + s] += u[r] * c[R * e + s];
    }
    return neg;
}

int ldl_factor(int ne, const double *a, const double *b, const double *d, double mu, double pivmin,
               double *c, double *D) {
    return ldl_factor_g(ne, 4, a, b, d, mu, pivmin, c, D);
}

int ldl_factor_r(int ne, int R, const double *a, const double *b, const double *d, double mu, double pivmin,
                 double *c, double *D) {
    return R == 4 ? ldl_factor_g(ne, 4, a, b, d, mu, pivmin, c, D) : ldl_factor_g(ne, 5, a, b, d, mu, pivmin, c, D);
}

/* x = (L D L^T)^-1 g */
INLINE void ldl_solve_g(int ne, int R, const double *a, const double *c, const double *D, const double *g,
                        double *x) {
    double s[MAX_RANK] = {0}, t[MAX_RANK] = {0};
    for (int e = 0; e < ne; e++) {
        const double *ae = a + R * e, *ce = c + R * e;
        double as = ae[0] * s[0];
        for (int r = 1; r < R; r++) as += ae[r] * s[r];
        double y = g[e] - as;
        for (int r = 0; r < R; r++) s[r] += ce[r] * y;
        x[e] = y / D[e];
    }
    for (int e = ne - 1; e >= 0; e--) {
        const double *ae = a + R * e, *ce = c + R * e;
        double ct = ce[0] * t[0];
        for (int r = 1; r < R; r++) ct += ce[r] * t[r];
        x[e] -= ct;
        for (int r = 0; r < R; r++) t[r] += ae[r] * x[e];
    }
}

void ldl_solve(int ne, const double *a, const double *c, const double *D, const double *g, double *x) {
    ldl_solve_g(ne, 4, a, c, D, g, x);
}

void ldl_solve_r(int ne, int R, const double *a, const double *c, const double *D, const double *g, double *x) {
    if (R == 4) ldl_solve_g(ne, 4, a, c, D, g, x);
    else ldl_solve_g(ne, 5, a, c, D, g, x);
}

/* y = H x: y_e = d_e x_e + a_e . sum_{f<e} b_f x_f + b_e . sum_{f>e} a_f x_f */
INLINE void hessian_product_g(int ne, int R, const double *a, const double *b, const double *d, const double *x,
                              double *y) {
    double s[MAX_RANK] = {0}, t[MAX_RANK] = {0};
    for (int e = 0; e < ne; e++) {
        const double *ae = a + R * e, *be = b + R * e;
        double acc = d[e] * x[e];
        for (int r = 0; r < R; r++) acc += ae[r] * s[r];
        y[e] = acc;
        for (int r = 0; r < R; r++) s[r] += be[r] * x[e];
    }
    for (int e = ne - 1; e >= 0; e--) {
        const double *ae = a + R * e, *be = b + R * e;
        double bt = be[0] * t[0];
        for (int r = 1; r < R; r++) bt += be[r] * t[r];
        y[e] += bt;
        for (int r = 0; r < R; r++) t[r] += ae[r] * x[e];
    }
}

void hessian_product(int ne, const double *a, const double *b, const double *d, const double *x, double *y) {
    hessian_product_g(ne, 4, a, b, d, x, y);
}

void hessian_product_r(int ne, int R, const double *a, const double *b, const double *d, const double *x,
                       double *y) {
    if (R == 4) hessian_product_g(ne, 4, a, b, d, x, y);
    else hessian_product_g(ne, 5, a, b, d, x, y);
}

/* U, g, the generators and the factor at mu = 0 into buf (layout above, rank 4 without
 * gravity, ng = W = NULL; rank 5 with it); returns the number of non-positive pivots
 * (0: H is positive definite), -1 if out of memory. */
int chain_eval_r(int n, const double *q, const double *k, const double *m, const double *B,
                 const double *ng, const double *W, double *buf) {
    int ne = 3 * n, R = ng ? 5 : 4;
    double *g = buf + OFF_G(ne), *a = buf + OFF_A(ne), *b = buf + OFF_BR(ne, R), *d = buf + OFF_DIAGR(ne, R);
    /* axes, world moments, world gravity moments */
    double *w = malloc(sizeof(double) * (size_t)(9 * n + 6 * n + 1));
    if (!w) return -1;
    double *mw = w + 9 * n, *nw = w + 12 * n;
    double R_[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, J[9], Rn[9], ay[3], az[3];
    double elastic = 0.0, magnetic = 0.0, weight = 0.0;
    for (int i = 0; i < n; i++) {
        joint(q + 3 * i, J, ay, az);
        /* axes before the joint turns: R_(i-1) e_x, R_(i-1) Rx e_y, R_(i-1) Rx Ry e_z */
        for (int r = 0; r < 3; r++) {
            w[9 * i + r] = R_[3 * r];
            w[9 * i + 3 + r] = R_[3 * r] * ay[0] + R_[3 * r + 1] * ay[1] + R_[3 * r + 2] * ay[2];
            w[9 * i + 6 + r] = R_[3 * r] * az[0] + R_[3 * r + 1] * az[1] + R_[3 * r + 2] * az[2];
        }
        matmul3(R_, J, Rn);
        for (int j = 0; j < 9; j++) R_[j] = Rn[j];
        matvec3(R_, m + 3 * i, mw + 3 * i);
        magnetic += mw[3 * i] * B[0] + mw[3 * i + 1] * B[1] + mw[3 * i + 2] * B[2];
        if (ng) {
            matvec3(R_, ng + 3 * i, nw + 3 * i);
            weight += nw[3 * i] * W[0] + nw[3 * i + 1] * W[1] + nw[3 * i + 2] * W[2];
        }
        for (int c = 0; c < 3; c++) elastic += k[3 * i + c] * q[3 * i + c] * q[3 * i + c];
    }
    buf[0] = ng ? 0.5 * elastic - magnetic - weight : 0.5 * elastic - magnetic;
    double M[3] = {0, 0, 0}, N[3] = {0, 0, 0};
    for (int i = n - 1; i >= 0; i--) {
        for (int r = 0; r < 3; r++) M[r] += mw[3 * i + r];
        double MB = M[0] * B[0] + M[1] * B[1] + M[2] * B[2];
        double C[3] = {M[1] * B[2] - M[2] * B[1], M[2] * B[0] - M[0] * B[2], M[0] * B[1] - M[1] * B[0]};
        double NW = 0.0, CN[3] = {0, 0, 0};
        if (ng) {
            for (int r = 0; r < 3; r++) N[r] += nw[3 * i + r];
            NW = N[0] * W[0] + N[1] * W[1] + N[2] * W[2];
            CN[0] = N[1] * W[2] - N[2] * W[1];
            CN[1] = N[2] * W[0] - N[0] * W[2];
            CN[2] = N[0] * W[1] - N[1] * W[0];
        }
        for (int j = 0; j < 3; j++) {
            int e = 3 * i + j;
            const double *we = w + 3 * e;
            double wb = we[0] * B[0] + we[1] * B[1] + we[2] * B[2];
            double wm = we[0] * M[0] + we[1] * M[1] + we[2] * M[2];
            double tau = we[0] * C[0] + we[1] * C[1] + we[2] * C[2];
            double *ae = a + R * e, *be = b + R * e;
            for (int r = 0; r < 3; r++) {
                ae[r] = wm * B[r] + MB * we[r] - wb * M[r];
                be[r] = we[r];
            }
            ae[3] = -wm;
            be[3] = wb;
            if (ng) {
                double ww = we[0] * W[0] + we[1] * W[1] + we[2] * W[2];
                double wn = we[0] * N[0] + we[1] * N[1] + we[2] * N[2];
                tau += we[0] * CN[0] + we[1] * CN[1] + we[2] * CN[2];
                for (int r = 0; r < 3; r++) {
                    ae[r] += wn * W[r];
                    ae[r] += NW * we[r];
                    ae[r] -= ww * N[r];
                }
                ae[4] = -wn;
                be[4] = ww;
            }
            g[e] = k[e] * q[e] - tau;
            double ab = ae[0] * be[0];
            for (int r = 1; r < R; r++) ab += ae[r] * be[r];
            d[e] = k[e] + ab;
        }
    }
    free(w);
    return ldl_factor_r(ne, R, a, b, d, 0.0, DBL_MIN, buf + OFF_CR(ne, R), buf + OFF_PIVR(ne, R));
}

int chain_eval(int n, const double *q, const double *k, const double *m, const double *B, double *buf) {
    return chain_eval_r(n, q, k, m, B, NULL, NULL, buf);
}

/* an upper bound of |H|_2: |H|_F, exactly, in O(n): sum d^2 + 2 sum_e a_e^T (sum_{f<e} b_f b_f^T) a_e */
INLINE double frobenius(int ne, int R, const double *a, const double *b, const double *d) {
    double S[MAX_RANK * MAX_RANK] = {0}, sum = 0.0;
    for (int e = 0; e < ne; e++) {
        const double *ae = a + R * e, *be = b + R * e;
        double quad = 0.0;
        for (int r = 0; r < R; r++)
            for (int s = 0; s < R; s++) quad += ae[r] * S[R * r + s] * ae[s];
        sum += d[e] * d[e] + 2.0 * quad;
        for (int r = 0; r < R; r++)
            for (int s = 0; s < R; s++) S[R * r + s] += be[r] * be[s];
    }
    return sqrt(sum);
}

static double normalize(int ne, double *x) {
    double s = 0.0;
    for (int e = 0; e < ne; e++) s += x[e] * x[e];
    s = sqrt(s);
    if (s > 0.0 && isfinite(s))
        for (int e = 0; e < ne; e++) x[e] /= s;
    return s;
}

/* Rayleigh quotient of a unit x (y: scratch) */
INLINE double rayleigh(int ne, int R, const double *a, const double *b, const double *d, const double *x,
                       double *y) {
    hessian_product_g(ne, R, a, b, d, x, y);
    double r = 0.0;
    for (int e = 0; e < ne; e++) r += x[e] * y[e];
    return r;
}

/* The smallest eigenvalue of H (generators a, b, d), to max(rtol |lambda|, 8 eps |H|_F).
 *
 * The inertia count (non-positive pivots of H - mu I, Sylvester's law of inertia) tells
 * whether mu lies below the smallest eigenvalue lambda. The search keeps lo (count 0,
 * with its positive definite factor) and hi >= lambda, and repeats: one step of inverse
 * iteration with the shift lo; its Rayleigh quotient rho (never below lambda) is
 * certified by one count at rho - tol, and otherwise lowers hi; then a count at
 * rho - |H x - rho x| (some eigenvalue lies within that of rho; near convergence to the
 * lowest, just below it) or, if that is outside (lo, hi) or the last such shift did not
 * halve the bracket, at its middle, raises lo or lowers hi. As lo nears lambda from
 * below, the inverse iteration converges fast and a certificate ends the search; at worst
 * it is bisection with the counts, the bracket halving at least every second step.
 * Starts from lo = 0 with the zero-shift factor (c0, D0) where H is positive definite
 * (pd0), else from lo = -1.01 |H|_F (below every eigenvalue).
 * work: (4 + 2 R) ne doubles (12 ne at rank 4), the first ne the start vector (zero: all ones), and on return the
 * last iterate (with a certificate: the eigenvector, to about sqrt(tol)). *counts: the
 * factorisations used. */
INLINE double min_eigenvalue_g(int ne, int R, const double *a, const double *b, const double *d, const double *c0,
                                const double *D0, int pd0, double rtol, double *work, int *counts) {
    double *x = work, *y = work + ne;
    double *slot[2][2] = {{work + 2 * ne, work + (2 + R) * ne}, {work + (3 + R) * ne, work + (3 + 2 * R) * ne}}; /* (c, D) */
    double normF = frobenius(ne, R, a, b, d);
    double atol = 8.0 * DBL_EPSILON * normF, pivmin = DBL_MIN + DBL_EPSILON * DBL_EPSILON * normF;
    double lo, hi = d[0];
    const double *c_lo, *D_lo;
    int spare = 0, nf = 0, bisect = 0;
    for (int e = 1; e < ne; e++)
        if (d[e] < hi) hi = d[e]; /* a diagonal entry is the Rayleigh quotient of a unit vector */
    if (pd0) {
        lo = 0.0;
        c_lo = c0;
        D_lo = D0;
    } else {
        lo = -1.01 * normF - pivmin;
        ldl_factor_g(ne, R, a, b, d, lo, pivmin, slot[spare][0], slot[spare][1]);
        nf++;
        c_lo = slot[spare][0];
        D_lo = slot[spare][1];
        spare = 1 - spare;
    }
    double s0 = normalize(ne, x); /* the caller's start vector */
    if (!(s0 > 0.0) || !isfinite(s0)) {
        for (int e = 0; e < ne; e++) x[e] = 1.0;
        normalize(ne, x);
    }
    for (int it = 0; it < 400; it++) {
        ldl_solve_g(ne, R, a, c_lo, D_lo, x, y);
        for (int e = 0; e < ne; e++) x[e] = y[e];
        double s = normalize(ne, x), mid = 0.5 * (lo + hi);
        if (s > 0.0 && isfinite(s)) {
            double rho = rayleigh(ne, R, a, b, d, x, y), rr = 0.0;
            for (int e = 0; e < ne; e++) rr += (y[e] - rho * x[e]) * (y[e] - rho * x[e]);
            double res = sqrt(rr); /* |H x - rho x| */
            double tol = fmax(rtol * fabs(rho), atol);
            if (rho <= hi + atol) {
                nf++;
                if (ldl_factor_g(ne, R, a, b, d, rho - tol, pivmin, slot[spare][0], slot[spare][1]) == 0) {
                    *counts = nf;
                    return rho;
                }
                if (rho - tol < hi) hi = rho - tol;
            }
            /* some eigenvalue lies within res of rho; near convergence to the lowest one,
             * rho - res is just below it (rho - lambda ~ res^2 / gap), a shift that makes
             * the next inverse iteration converge fast */
            if (!bisect && rho - res > lo && rho - res < hi) mid = rho - res;
        }
        if (hi - lo <= fmax(rtol * fmax(fabs(lo), fabs(hi)), atol)) break;
        double width = hi - lo;
        nf++;
        if (ldl_factor_g(ne, R, a, b, d, mid, pivmin, slot[spare][0], slot[spare][1]) == 0) {
            lo = mid;
            c_lo = slot[spare][0];
            D_lo = slot[spare][1];
            spare = 1 - spare;
        } else {
            hi = mid;
        }
        /* a shift that did not halve the bracket is followed by a plain bisection step, so
         * that the bracket halves at least every second iteration */
        bisect = !bisect && hi - lo > 0.5 * width;
    }
    *counts = nf;
    return 0.5 * (lo + hi);
}

double min_eigenvalue(int ne, const double *a, const double *b, const double *d, const double *c0,
                      const double *D0, int pd0, double rtol, double *work, int *counts) {
    return min_eigenvalue_g(ne, 4, a, b, d, c0, D0, pd0, rtol, work, counts);
}

/* work: (4 + 2 R) ne doubles (12 ne at rank 4) */
double min_eigenvalue_r(int ne, int R, const double *a, const double *b, const double *d, const double *c0,
                        const double *D0, int pd0, double rtol, double *work, int *counts) {
    return R == 4 ? min_eigenvalue_g(ne, 4, a, b, d, c0, D0, pd0, rtol, work, counts)
                  : min_eigenvalue_g(ne, 5, a, b, d, c0, D0, pd0, rtol, work, counts);
}
