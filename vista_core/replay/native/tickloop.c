/* The replay's tick loop in C: the same per-tick IK, joint servo physics and distance monitor as
 * vista_core/replay/{ik,sim,collisions}.py, without the Python interpreter between MuJoCo calls.
 *
 * Python remains the reference; this file follows it operation by operation (see native.py):
 *
 *   - PairDistances  (collisions.py): exact distances of every pair that may be within `reach`,
 *     pairs provably farther skipped by the per-geom odometer bound.
 *   - ik_solve       (ik.py TickIK.solve/_step): per iteration the frame-task QP and the
 *     null-space QP (posture, joint-limit push, clearance), both solved by daqp (its own C entry
 *     point, daqp_quadprog, handed over by Python at load time), then q <- q + dq.
 *   - run_ticks      (engine.py score_episode's loop): IK, fingers, physics substeps, monitor.
 *
 * Units: metres, radians, seconds; poses are world-frame (pos xyz, quat wxyz). Matrices are
 * row-major. The SE(3) maths (log, its right Jacobian inverse, adjoints) is the standard one
 * (Sola et al., "A micro Lie theory", eqs. 174-180), the same operations as mink's FrameTask.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <mujoco/mujoco.h>

/* ---------------------------------------------------------------------------------- daqp ABI */
/* daqp 0.11 (csrc/include/types.h, api.h): the problem and result structs of daqp_quadprog. */
typedef struct {
  int n, m, ms;
  double *H, *f, *A, *bupper, *blower;
  int *sense;
  int *break_points;
  int nh;
  int problem_type;
} daqp_problem;

typedef struct {
  double *x, *lam;
  double fval, soft_slack;
  int exitflag, iter, nodes;
  double solve_time, setup_time;
} daqp_result;

typedef void (*daqp_quadprog_fn)(daqp_result *, daqp_problem *, void *settings);
static daqp_quadprog_fn quadprog = NULL;

/* the solver's entry point (NULL settings: daqp's defaults, as daqp.solve passes them) */
void vista_set_quadprog(void *fn) { quadprog = (daqp_quadprog_fn)fn; }

/* the struct sizes Python must agree with (a check against a mismatched build) */
int vista_abi(void) { return 3; }

static double now_s(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* ----------------------------------------------------------------------------- pair distances */
typedef struct {
  int P, G;
  const int *ga, *gb;   /* geom ids per pair (P) */
  const int *geoms;     /* distinct geoms (G) */
  const int *ia, *ib;   /* pair -> index into geoms (P) */
  const double *r_rot;  /* bounding radius / sqrt 2 (G) */
  double reach, cap;
  int exhaustive;
  /* state */
  int has_pose;
  double *pose;         /* G x 12: xpos, xmat at the last call */
  double *odometer;     /* G */
  double *budget;       /* P */
  double *fromto;       /* P x 6 */
  long resolved;
  /* the last query's result */
  int n_out;
  int *out_i;
  double *out_d;
} pair_distances;

/* Every pair closer than reach in d's state (geom poses from its last kinematics pass). */
static void pd_query(pair_distances *p, const mjModel *m, mjData *d) {
  p->n_out = 0;
  if (p->P == 0) return;
  for (int g = 0; g < p->G; g++) {
    const double *xp = d->geom_xpos + 3 * p->geoms[g], *xm = d->geom_xmat + 9 * p->geoms[g];
    double *old = p->pose + 12 * g;
    if (p->has_pose) {
      double s1 = 0, s2 = 0;
      for (int i = 0; i < 3; i++) { double e = xp[i] - old[i]; s1 += e * e; }
      for (int i = 0; i < 9; i++) { double e = xm[i] - old[3 + i]; s2 += e * e; }
      p->odometer[g] += sqrt(s1) + p->r_rot[g] * sqrt(s2);
    }
    memcpy(old, xp, 3 * sizeof(double));
    memcpy(old + 3, xm, 9 * sizeof(double));
  }
  p->has_pose = 1;
  for (int k = 0; k < p->P; k++) {
    double odo = p->odometer[p->ia[k]] + p->odometer[p->ib[k]];
    if (!p->exhaustive && !(odo >= p->budget[k])) continue;
    double *ft = p->fromto + 6 * k;
    double dist = mj_geomDistance(m, d, p->ga[k], p->gb[k], p->cap, ft);
    p->budget[k] = odo + (dist - p->reach);
    p->resolved++;
    if (dist < p->reach) {
      p->out_i[p->n_out] = k;
      p->out_d[p->n_out] = dist;
      p->n_out++;
    }
  }
}

pair_distances *vista_pd_new(int P, const int *pairs, int G, const int *geoms, const int *ia, const int *ib,
                             const double *r_rot, double reach, double cap) {
  pair_distances *p = calloc(1, sizeof(pair_distances));
  int *ga = malloc(sizeof(int) * (P + 1)), *gb = malloc(sizeof(int) * (P + 1));
  int *gg = malloc(sizeof(int) * (G + 1)), *pa = malloc(sizeof(int) * (P + 1)), *pb = malloc(sizeof(int) * (P + 1));
  double *rr = malloc(sizeof(double) * (G + 1));
  for (int k = 0; k < P; k++) { ga[k] = pairs[2 * k]; gb[k] = pairs[2 * k + 1]; pa[k] = ia[k]; pb[k] = ib[k]; }
  for (int g = 0; g < G; g++) { gg[g] = geoms[g]; rr[g] = r_rot[g]; }
  p->P = P; p->G = G; p->ga = ga; p->gb = gb; p->geoms = gg; p->ia = pa; p->ib = pb; p->r_rot = rr;
  p->reach = reach; p->cap = cap;
  p->pose = calloc(12 * (size_t)G + 1, sizeof(double));
  p->odometer = calloc((size_t)G + 1, sizeof(double));
  p->budget = malloc(sizeof(double) * (P + 1));
  for (int k = 0; k < P; k++) p->budget[k] = -INFINITY;
  p->fromto = calloc(6 * (size_t)P + 1, sizeof(double));
  p->out_i = malloc(sizeof(int) * (P + 1));
  p->out_d = malloc(sizeof(double) * (P + 1));
  return p;
}

void vista_pd_free(pair_distances *p) {
  if (!p) return;
  free((void *)p->ga); free((void *)p->gb); free((void *)p->geoms); free((void *)p->ia); free((void *)p->ib);
  free((void *)p->r_rot); free(p->pose); free(p->odometer); free(p->budget); free(p->fromto);
  free(p->out_i); free(p->out_d); free(p);
}

void vista_pd_set_exhaustive(pair_distances *p, int on) { p->exhaustive = on; }
long vista_pd_resolved(const pair_distances *p) { return p->resolved; }

/* ---------------------------------------------------------------------------------- SE(3) */
static const double TINY = 1e-10;

static void quat_mul(double *o, const double *a, const double *b) {
  o[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
  o[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
  o[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
  o[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
}

/* o = R(q) v for a unit quaternion q (wxyz): v + w t + u x t with t = 2 u x v */
static void quat_apply(double *o, const double *q, const double *v) {
  double w = q[0], x = q[1], y = q[2], z = q[3];
  double tx = 2.0 * (y * v[2] - z * v[1]), ty = 2.0 * (z * v[0] - x * v[2]), tz = 2.0 * (x * v[1] - y * v[0]);
  o[0] = v[0] + w * tx + (y * tz - z * ty);
  o[1] = v[1] + w * ty + (z * tx - x * tz);
  o[2] = v[2] + w * tz + (x * ty - y * tx);
}

static void mat3_mul(double *C, const double *A, const double *B) {
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

static void mat3_T(double *o, const double *a) {
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) o[3 * i + j] = a[3 * j + i];
}

static void hat(double *S, const double *v) {
  S[0] = 0; S[1] = -v[2]; S[2] = v[1];
  S[3] = v[2]; S[4] = 0; S[5] = -v[0];
  S[6] = -v[1]; S[7] = v[0]; S[8] = 0;
}

/* unit quaternion (wxyz) of a rotation matrix, Shepperd's branches, renormalised */
static void mat_to_quat(double *q, const double *R) {
  double tr = R[0] + R[4] + R[8], s;
  if (tr > 0.0) {
    s = 2.0 * sqrt(tr + 1.0);
    q[0] = 0.25 * s; q[1] = (R[7] - R[5]) / s; q[2] = (R[2] - R[6]) / s; q[3] = (R[3] - R[1]) / s;
  } else if (R[0] > R[4] && R[0] > R[8]) {
    s = 2.0 * sqrt(1.0 + R[0] - R[4] - R[8]);
    q[0] = (R[7] - R[5]) / s; q[1] = 0.25 * s; q[2] = (R[1] + R[3]) / s; q[3] = (R[2] + R[6]) / s;
  } else if (R[4] > R[8]) {
    s = 2.0 * sqrt(1.0 + R[4] - R[0] - R[8]);
    q[0] = (R[2] - R[6]) / s; q[1] = (R[1] + R[3]) / s; q[2] = 0.25 * s; q[3] = (R[5] + R[7]) / s;
  } else {
    s = 2.0 * sqrt(1.0 + R[8] - R[0] - R[4]);
    q[0] = (R[3] - R[1]) / s; q[1] = (R[2] + R[6]) / s; q[2] = (R[5] + R[7]) / s; q[3] = 0.25 * s;
  }
  double nrm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  if (nrm > 0.0) for (int i = 0; i < 4; i++) q[i] *= 1.0 / nrm;
}

/* out = a^-1 b for poses (wxyz, xyz) */
static void se3_between(double *out, const double *a, const double *b) {
  double ai[4] = {a[0], -a[1], -a[2], -a[3]}, nt[3] = {-a[4], -a[5], -a[6]}, ti[3], r[3];
  quat_apply(ti, ai, nt);
  quat_mul(out, ai, b);
  quat_apply(r, ai, b + 4);
  for (int i = 0; i < 3; i++) out[4 + i] = r[i] + ti[i];
}

/* so(3) log of a unit quaternion: angle-axis (rad), w >= 0 hemisphere */
static void so3_log(double *w, const double *q) {
  double s = q[0] < 0.0 ? -1.0 : 1.0, v[3] = {s * q[1], s * q[2], s * q[3]};
  double nrm = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
  if (nrm < TINY) { w[0] = w[1] = w[2] = 0.0; return; }
  for (int i = 0; i < 3; i++) v[i] *= 1.0 / nrm;
  double angle = 2.0 * atan2(nrm, s * q[0]);
  for (int i = 0; i < 3; i++) w[i] = angle * v[i];
}

/* se(3) log: tangent (v, w) with v = V(w)^-1 t */
static void se3_log(double *tan, const double *T) {
  double w[3], S[9], S2[9], Vi[9];
  so3_log(w, T);
  double th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], th = sqrt(th2), coef;
  hat(S, w);
  mat3_mul(S2, S, S);
  if (th2 < TINY) coef = 1.0 / 12.0;
  else coef = (1.0 - 0.5 * th * cos(0.5 * th) / sin(0.5 * th)) / th2;
  for (int i = 0; i < 9; i++) Vi[i] = -0.5 * S[i] + coef * S2[i];
  Vi[0] += 1.0; Vi[4] += 1.0; Vi[8] += 1.0;
  const double *t = T + 4;
  for (int i = 0; i < 3; i++) tan[i] = Vi[3 * i] * t[0] + Vi[3 * i + 1] * t[1] + Vi[3 * i + 2] * t[2];
  tan[3] = w[0]; tan[4] = w[1]; tan[5] = w[2];
}

/* the inverse of SO(3)'s left Jacobian at w */
static void so3_ljac_inv(double *J, const double *w) {
  double th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], th = sqrt(th2), beta;
  if (th < TINY) beta = (1.0 / 12.0) * (1.0 + th2 / 60.0 * (1.0 + th2 / 42.0 * (1.0 + th2 / 40.0)));
  else beta = (1.0 / th2) * (1.0 - (th * sin(th) / (2.0 * (1.0 - cos(th)))));
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) J[3 * i + j] = beta * (w[i] * w[j] - (i == j ? th2 : 0.0));
  double h[3] = {-0.5 * w[0], -0.5 * w[1], -0.5 * w[2]};
  J[1] += -h[2]; J[2] += h[1]; J[3] += h[2]; J[5] += -h[0]; J[6] += -h[1]; J[7] += h[0];
  J[0] += 1.0; J[4] += 1.0; J[8] += 1.0;
}

/* the coupling block Q(v, w) of SE(3)'s left Jacobian (Sola eq. 180) */
static void se3_Q(double *Q, const double *c) {
  const double *v = c, *w = c + 3;
  double th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], th = sqrt(th2), B, C, D;
  if (th2 < TINY) {
    B = 1.0 / 6.0 + th2 / 120.0;
    C = -1.0 / 24.0 + th2 / 720.0;
    D = -1.0 / 60.0;
  } else {
    double th4 = th2 * th2, s = sin(th), co = cos(th);
    B = (th - s) / (th2 * th);
    C = (1.0 - 0.5 * th2 - co) / th4;
    D = (2.0 * th - 3.0 * s + th * co) / (2.0 * th4 * th);
  }
  double V[9], W[9], VW[9], WV[9], WVW[9], VWW[9], VWWt[9], WVWW[9], WWVW[9];
  hat(V, v); hat(W, w);
  mat3_mul(VW, V, W);
  mat3_T(WV, VW);
  mat3_mul(WVW, WV, W);
  mat3_mul(VWW, VW, W);
  mat3_T(VWWt, VWW);
  mat3_mul(WVWW, WVW, W);
  mat3_mul(WWVW, W, WVW);
  for (int i = 0; i < 9; i++)
    Q[i] = 0.5 * V[i] + B * (WV[i] + VW[i] + WVW[i]) - C * (VWW[i] - VWWt[i] - 3.0 * WVW[i]) + D * (WVWW[i] + WWVW[i]);
}

/* jlog(T): the right Jacobian inverse of SE(3) at log(T), 6 x 6 */
static void se3_jlog(double *Jl, const double *T) {
  double tan[6], neg[6], Q[9], L[9], QL[9], LQL[9];
  se3_log(tan, T);
  for (int i = 0; i < 6; i++) neg[i] = -tan[i];
  memset(Jl, 0, 36 * sizeof(double));
  if (neg[3] * neg[3] + neg[4] * neg[4] + neg[5] * neg[5] < TINY) {
    for (int i = 0; i < 6; i++) Jl[7 * i] = 1.0;
    return;
  }
  se3_Q(Q, neg);
  so3_ljac_inv(L, neg + 3);
  mat3_mul(QL, Q, L);
  mat3_mul(LQL, L, QL);
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) {
      Jl[6 * i + j] = L[3 * i + j];
      Jl[6 * (i + 3) + j + 3] = L[3 * i + j];
      Jl[6 * i + j + 3] = -LQL[3 * i + j];
    }
}

/* ------------------------------------------------------------------------------------ IK */
typedef struct {
  /* model and the IK's own data (its qpos is the configuration) */
  const mjModel *m;
  mjData *d;
  int n;                    /* QP variables */
  const int *dofs;          /* (n) */
  const double *lo, *hi;    /* joint range (n) */
  const double *lo_lim, *hi_lim, *budget, *wq, *edge, *home;  /* (n) */
  int n_arms;
  const int *sites;         /* (n_arms) */
  double cost[6];
  double damping, posture_gain, limit_cost, clearance_m, clearance_cost, dmin, detect, tol_pos, tol_rot;
  int avoidance;
  pair_distances *pd;       /* NULL: no distance terms */
  /* results of the last solve */
  int active;
  /* work */
  double *jac, *Jf, *ef, *H, *c, *q, *lo_b, *hi_b, *A, *bu, *bl, *x, *grads, *dists, *dq, *grad_nv, *jac1, *jac2;
  double *H2, *c2, *A2, *bu2, *bl2, *x2, *lam, *jb;
  int *sense, *sense2;
  double target[4 * 7];
  int n_near;
} tick_ik;

typedef struct {
  const mjModel *m;
  mjData *d;
  int n, n_arms, avoidance;
  const int *dofs, *sites;
  const double *lo, *hi, *lo_lim, *hi_lim, *budget, *wq, *edge, *home;
  const double *cost;
  double damping, posture_gain, limit_cost, clearance_m, clearance_cost, dmin, detect, tol_pos, tol_rot;
  pair_distances *pd;
} tick_ik_spec;

static double *dup(const double *a, int n) {
  double *o = malloc(sizeof(double) * (n + 1));
  memcpy(o, a, sizeof(double) * n);
  return o;
}

tick_ik *vista_ik_new(const tick_ik_spec *s) {
  if (s->n_arms > 4) return NULL;
  tick_ik *k = calloc(1, sizeof(tick_ik));
  int n = s->n, nv = s->m->nv, P = s->pd ? s->pd->P : 0, rows = 6 * s->n_arms;
  k->m = s->m; k->d = s->d; k->n = n; k->n_arms = s->n_arms; k->avoidance = s->avoidance;
  int *dofs = malloc(sizeof(int) * (n + 1)), *sites = malloc(sizeof(int) * (s->n_arms + 1));
  memcpy(dofs, s->dofs, sizeof(int) * n);
  memcpy(sites, s->sites, sizeof(int) * s->n_arms);
  k->dofs = dofs; k->sites = sites;
  k->lo = dup(s->lo, n); k->hi = dup(s->hi, n); k->lo_lim = dup(s->lo_lim, n); k->hi_lim = dup(s->hi_lim, n);
  k->budget = dup(s->budget, n); k->wq = dup(s->wq, n); k->edge = dup(s->edge, n); k->home = dup(s->home, n);
  memcpy(k->cost, s->cost, sizeof(k->cost));
  k->damping = s->damping; k->posture_gain = s->posture_gain; k->limit_cost = s->limit_cost;
  k->clearance_m = s->clearance_m; k->clearance_cost = s->clearance_cost; k->dmin = s->dmin; k->detect = s->detect;
  k->tol_pos = s->tol_pos; k->tol_rot = s->tol_rot; k->pd = s->pd;
  int mq = n + rows + P;
  k->jac = calloc(6 * (size_t)nv, sizeof(double));
  k->Jf = calloc((size_t)rows * n, sizeof(double));
  k->ef = calloc(rows, sizeof(double));
  k->H = calloc((size_t)n * n, sizeof(double));
  k->c = calloc(n, sizeof(double));
  k->q = calloc(n, sizeof(double));
  k->lo_b = calloc(n, sizeof(double));
  k->hi_b = calloc(n, sizeof(double));
  k->A = calloc((size_t)(P + 1) * n, sizeof(double));
  k->bu = calloc(mq, sizeof(double));
  k->bl = calloc(mq, sizeof(double));
  k->x = calloc(n, sizeof(double));
  k->x2 = calloc(n, sizeof(double));
  k->lam = calloc(mq, sizeof(double));
  k->grads = calloc((size_t)(P + 1) * n, sizeof(double));
  k->dists = calloc(P + 1, sizeof(double));
  k->dq = calloc(nv, sizeof(double));
  k->grad_nv = calloc(nv, sizeof(double));
  k->jac1 = calloc(3 * (size_t)nv, sizeof(double));
  k->jac2 = calloc(3 * (size_t)nv, sizeof(double));
  k->H2 = calloc((size_t)n * n, sizeof(double));
  k->c2 = calloc(n, sizeof(double));
  k->jb = calloc(6 * (size_t)n, sizeof(double));
  k->A2 = calloc((size_t)(rows + P + 1) * n, sizeof(double));
  k->bu2 = calloc(mq, sizeof(double));
  k->bl2 = calloc(mq, sizeof(double));
  k->sense = calloc(mq, sizeof(int));
  k->sense2 = calloc(mq, sizeof(int));
  return k;
}

void vista_ik_free(tick_ik *k) {
  if (!k) return;
  void *bufs[] = {(void *)k->dofs, (void *)k->sites, (void *)k->lo, (void *)k->hi, (void *)k->lo_lim, (void *)k->hi_lim,
                  (void *)k->budget, (void *)k->wq, (void *)k->edge, (void *)k->home, k->jac, k->Jf, k->ef, k->H, k->c,
                  k->q, k->lo_b, k->hi_b, k->A, k->bu, k->bl, k->x, k->x2, k->lam, k->grads, k->dists, k->dq, k->grad_nv,
                  k->jac1, k->jac2, k->H2, k->c2, k->jb, k->A2, k->bu2, k->bl2, k->sense, k->sense2};
  for (size_t i = 0; i < sizeof(bufs) / sizeof(bufs[0]); i++) free(bufs[i]);
  free(k);
}

int vista_ik_active(const tick_ik *k) { return k->active; }

static void kinematics(const mjModel *m, mjData *d) {
  mj_kinematics(m, d);
  mj_comPos(m, d);
}

/* the frame task of arm i: weighted Jacobian rows J (6 x n) and weighted error e (6) */
static void frame_residual(tick_ik *k, int i, double *J, double *e) {
  const mjModel *m = k->m;
  mjData *d = k->d;
  int nv = m->nv, n = k->n, site = k->sites[i];
  const double *R = d->site_xmat + 9 * site, *tgt = k->target + 7 * i;
  double frame[7], Tb[7], Jl[36], Rt[9], tan[6];
  mat_to_quat(frame, R);
  memcpy(frame + 4, d->site_xpos + 3 * site, 3 * sizeof(double));
  mj_jacSite(m, d, k->jac, k->jac + 3 * nv, site);
  mat3_T(Rt, R);
  /* jb = blockdiag(R^T, R^T) J_site[:, dofs] (the site's body-frame Jacobian) */
  double *jb = k->jb;
  for (int r = 0; r < 6; r++) {
    const double *Rrow = Rt + 3 * (r % 3), *base = k->jac + (r < 3 ? 0 : 3 * nv);
    for (int j = 0; j < n; j++) {
      int c = k->dofs[j];
      jb[r * n + j] = Rrow[0] * base[c] + Rrow[1] * base[nv + c] + Rrow[2] * base[2 * nv + c];
    }
  }
  se3_between(Tb, tgt, frame);  /* T_tb = target^-1 frame */
  se3_jlog(Jl, Tb);
  for (int r = 0; r < 6; r++)
    for (int j = 0; j < n; j++) {
      double s = 0.0;
      for (int t = 0; t < 6; t++) s += Jl[6 * r + t] * jb[t * n + j];
      J[r * n + j] = k->cost[r] * -s;
    }
  se3_between(Tb, frame, tgt);  /* rminus(target, frame) = log(frame^-1 target) */
  se3_log(tan, Tb);
  for (int r = 0; r < 6; r++) e[r] = k->cost[r] * -tan[r];
}

/* distances and gradients over the QP's dofs of every moving pair within reach */
static void near_pairs(tick_ik *k) {
  k->n_near = 0;
  if (!k->pd) return;
  const mjModel *m = k->m;
  mjData *d = k->d;
  int nv = m->nv, n = k->n;
  pd_query(k->pd, m, d);
  for (int r = 0; r < k->pd->n_out; r++) {
    int p = k->pd->out_i[r], g1 = k->pd->ga[p], g2 = k->pd->gb[p];
    const double *ft = k->pd->fromto + 6 * p;
    double nrm[3] = {ft[3] - ft[0], ft[4] - ft[1], ft[5] - ft[2]};
    mju_normalize3(nrm);
    mj_jac(m, d, k->jac2, NULL, ft + 3, m->geom_bodyid[g2]);
    mj_jac(m, d, k->jac1, NULL, ft, m->geom_bodyid[g1]);
    for (int j = 0; j < n; j++) {
      int c = k->dofs[j];
      k->grads[r * n + j] = nrm[0] * (k->jac2[c] - k->jac1[c]) + nrm[1] * (k->jac2[nv + c] - k->jac1[nv + c]) +
                            nrm[2] * (k->jac2[2 * nv + c] - k->jac1[2 * nv + c]);
    }
    k->dists[r] = k->pd->out_d[r];
  }
  k->n_near = k->pd->n_out;
}

static int solve_qp(int n, int m, int ms, double *H, double *f, double *A, double *bu, double *bl, int *sense, double *x,
                    double *lam) {
  daqp_problem qp = {n, m, ms, H, f, m > ms ? A : NULL, m ? bu : NULL, m ? bl : NULL, m ? sense : NULL, NULL, 0, 0};
  daqp_result res = {x, m ? lam : NULL, 0, 0, 0, 0, 0, 0, 0};
  quadprog(&res, &qp, NULL);
  return res.exitflag;
}

/* one iteration from the current q (dq over all dofs into k->dq) */
static void ik_step(tick_ik *k, const double *q_tick) {
  const mjModel *m = k->m;
  mjData *d = k->d;
  int n = k->n, rows = 6 * k->n_arms, nv = m->nv;
  for (int i = 0; i < k->n_arms; i++) frame_residual(k, i, k->Jf + 6 * i * n, k->ef + 6 * i);
  /* H = damping I + Jf^T Jf, c = -(ef^T Jf) */
  for (int a = 0; a < n; a++) {
    for (int b = 0; b < n; b++) {
      double s = 0.0;
      for (int r = 0; r < rows; r++) s += k->Jf[r * n + a] * k->Jf[r * n + b];
      k->H[a * n + b] = (a == b ? k->damping : 0.0) + s;
    }
    double s = 0.0;
    for (int r = 0; r < rows; r++) s += k->ef[r] * k->Jf[r * n + a];
    k->c[a] = -s;
  }
  for (int j = 0; j < n; j++) {
    double q = d->qpos[k->dofs[j]], moved = q - q_tick[k->dofs[j]];
    k->q[j] = q;
    k->lo_b[j] = fmin(fmax(k->lo_lim[j] - 0.95 * q, -k->budget[j] - moved), 0.0);
    k->hi_b[j] = fmax(fmin(k->hi_lim[j] - 0.95 * q, k->budget[j] - moved), 0.0);
  }
  memcpy(k->bu, k->hi_b, n * sizeof(double));
  memcpy(k->bl, k->lo_b, n * sizeof(double));
  int nA = 0;
  k->active = 0;
  near_pairs(k);
  if (k->avoidance) {
    for (int r = 0; r < k->n_near; r++) {
      double dist = k->dists[r];
      if (!(dist < k->detect)) continue;
      double sign = copysign(1.0, -dist), h = dist > k->dmin ? 0.85 * (dist - k->dmin) : 0.0;
      for (int j = 0; j < n; j++) k->A[nA * n + j] = sign * k->grads[r * n + j];
      k->bu[n + nA] = h;
      k->bl[n + nA] = -1e20;
      if (h < 0.85 * 0.005) k->active = 1;
      nA++;
    }
  }
  memset(k->dq, 0, nv * sizeof(double));
  for (int i = 0; i < n + nA; i++) k->sense[i] = 0;
  if (solve_qp(n, n + nA, n, k->H, k->c, k->A, k->bu, k->bl, k->sense, k->x, k->lam) < 1) return;
  if (rows < n) {
    double *H2 = k->H2, *c2 = k->c2;
    memset(H2, 0, (size_t)n * n * sizeof(double));
    for (int j = 0; j < n; j++) {
      H2[j * n + j] = k->wq[j] + 1e-9;
      c2[j] = k->wq[j] * k->posture_gain * (k->q[j] - k->home[j]);
      double room_lo = k->q[j] - k->lo[j], room_hi = k->hi[j] - k->q[j];
      double push = (room_lo < k->edge[j] ? k->edge[j] - room_lo : 0.0) - (room_hi < k->edge[j] ? k->edge[j] - room_hi : 0.0);
      if (push != 0.0) {
        H2[j * n + j] += k->limit_cost;
        c2[j] -= k->limit_cost * k->posture_gain * push;
      }
    }
    if (k->clearance_cost > 0) {
      double w = sqrt(k->clearance_cost);
      for (int r = 0; r < k->n_near; r++) {
        if (!(k->dists[r] < k->clearance_m)) continue;
        const double *g = k->grads + r * n;
        double res = w * (k->dists[r] - k->clearance_m);
        for (int a = 0; a < n; a++) {
          double ga = w * g[a];
          for (int b = 0; b < n; b++) H2[a * n + b] += ga * (w * g[b]);
          c2[a] += res * ga;
        }
      }
    }
    /* the frame tasks' motion held: Jf dq = Jf x, then the collision rows */
    memcpy(k->A2, k->Jf, (size_t)rows * n * sizeof(double));
    memcpy(k->A2 + (size_t)rows * n, k->A, (size_t)nA * n * sizeof(double));
    memcpy(k->bu2, k->bu, n * sizeof(double));
    memcpy(k->bl2, k->bl, n * sizeof(double));
    for (int r = 0; r < rows; r++) {
      double s = 0.0;
      for (int j = 0; j < n; j++) s += k->Jf[r * n + j] * k->x[j];
      k->bu2[n + r] = k->bl2[n + r] = s;
    }
    memcpy(k->bu2 + n + rows, k->bu + n, nA * sizeof(double));
    memcpy(k->bl2 + n + rows, k->bl + n, nA * sizeof(double));
    int m2 = n + rows + nA;
    for (int i = 0; i < m2; i++) k->sense2[i] = (i >= n && i < n + rows) ? 5 : 0;
    if (solve_qp(n, m2, n, H2, c2, k->A2, k->bu2, k->bl2, k->sense2, k->x2, k->lam) >= 1)
      memcpy(k->x, k->x2, n * sizeof(double));
  }
  for (int j = 0; j < n; j++) k->dq[k->dofs[j]] = k->x[j];
}

/* Joint targets reaching targets (n_arms x 7: pos, quat wxyz; given: which arms' targets are new,
 * NULL: all) from q_start; q_out (nq) gets the
 * solution, errs (n_arms x 2) the last position (m) and rotation (rad) errors. Returns the
 * iterations made; *converged whether every arm is within the tolerances. */
int vista_ik_solve(tick_ik *k, const double *targets, const unsigned char *given, const double *q_start, int max_iters,
                   double *q_out, int *converged, double *errs) {
  const mjModel *m = k->m;
  mjData *d = k->d;
  memcpy(d->qpos, q_start, m->nq * sizeof(double));
  kinematics(m, d);
  for (int i = 0; i < k->n_arms; i++) {
    if (given && !given[i]) continue;  /* an arm not given keeps its last target */
    /* the target pose as (quat, pos), as the frame task stores it */
    memcpy(k->target + 7 * i, targets + 7 * i + 3, 4 * sizeof(double));
    memcpy(k->target + 7 * i + 4, targets + 7 * i, 3 * sizeof(double));
  }
  int it = 0, conv = 0;
  for (it = 1; it <= max_iters; it++) {
    ik_step(k, q_start);
    mj_integratePos(m, d->qpos, k->dq, 1.0);
    kinematics(m, d);
    conv = 1;
    for (int i = 0; i < k->n_arms; i++) {
      if (given && !given[i]) continue;  /* only the given arms are checked */
      int site = k->sites[i];
      double frame[7], Tb[7], e[6];
      mat_to_quat(frame, d->site_xmat + 9 * site);
      memcpy(frame + 4, d->site_xpos + 3 * site, 3 * sizeof(double));
      se3_between(Tb, frame, k->target + 7 * i);
      se3_log(e, Tb);
      errs[2 * i] = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
      errs[2 * i + 1] = sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5]);
      conv = conv && errs[2 * i] < k->tol_pos && errs[2 * i + 1] < k->tol_rot;
    }
    if (conv) break;
  }
  if (it > max_iters) it = max_iters;
  memcpy(q_out, d->qpos, m->nq * sizeof(double));
  *converged = conv;
  return it;
}

/* ------------------------------------------------------------------------------- the replay */
typedef struct {
  const mjModel *m;       /* the simulation's model (its own timestep, contacts off) */
  mjData *d;
  int nu, substeps;
  const int *act_qpos;    /* (nu) */
  const double *ff;       /* kv / kp (nu) */
  double tick_s;
  double *q_target;       /* (nq) the last commanded targets */
} servo_sim;

static void sim_tick(servo_sim *s, const double *q_new) {
  const mjModel *m = s->m;
  mjData *d = s->d;
  for (int t = 1; t <= s->substeps; t++) {
    double frac = (double)t / (double)s->substeps;
    for (int i = 0; i < s->nu; i++) {
      int a = s->act_qpos[i];
      double dq = q_new[a] - s->q_target[a];
      d->ctrl[i] = (s->q_target[a] + frac * dq) + s->ff[i] * (dq / s->tick_s);
    }
    mj_step(m, d);
  }
  memcpy(s->q_target, q_new, m->nq * sizeof(double));
  mj_kinematics(m, d);
}

/* score_episode's loop over T ticks. targets: T x n_arms x 7; fingers: n_f addresses and T x n_f
 * values; q_cmds: (T + 1) x nq with row 0 the settled start (it is the simulation's state). Out:
 * site_pos (T x n_arms x 3), site_mat (T x n_arms x 9), min_dist (T), pair_idx (T), ik_ok (T),
 * q_hist (T x nq, may be NULL), timing (ik, physics, collision seconds). */
int vista_run_ticks(tick_ik *k, servo_sim *s, pair_distances *mon, int T, const double *targets, int n_f,
                    const int *f_adr, const double *f_val, int max_iters, double *q_cmds, double *site_pos,
                    double *site_mat, double *min_dist, int *pair_idx, unsigned char *ik_ok, double *q_hist,
                    double *timing) {
  const mjModel *m = s->m;
  int nq = m->nq, A = k->n_arms;
  double errs[8], t_ik = 0, t_phys = 0, t_col = 0;
  for (int t = 0; t < T; t++) {
    double *q_new = q_cmds + (size_t)(t + 1) * nq;
    int conv = 0;
    double t0 = now_s();
    vista_ik_solve(k, targets + (size_t)t * A * 7, NULL, q_cmds + (size_t)t * nq, max_iters, q_new, &conv, errs);
    double t1 = now_s();
    for (int f = 0; f < n_f; f++) q_new[f_adr[f]] = f_val[(size_t)t * n_f + f];
    sim_tick(s, q_new);
    double t2 = now_s();
    for (int i = 0; i < A; i++) {
      int site = k->sites[i];
      memcpy(site_pos + ((size_t)t * A + i) * 3, s->d->site_xpos + 3 * site, 3 * sizeof(double));
      memcpy(site_mat + ((size_t)t * A + i) * 9, s->d->site_xmat + 9 * site, 9 * sizeof(double));
    }
    pd_query(mon, m, s->d);
    double best = mon->reach;
    int bi = -1;
    for (int r = 0; r < mon->n_out; r++)
      if (bi < 0 || mon->out_d[r] < best) { best = mon->out_d[r]; bi = mon->out_i[r]; }
    min_dist[t] = best;
    pair_idx[t] = bi;
    double t3 = now_s();
    ik_ok[t] = (unsigned char)conv;
    if (q_hist) memcpy(q_hist + (size_t)t * nq, s->d->qpos, nq * sizeof(double));
    t_ik += t1 - t0; t_phys += t2 - t1; t_col += t3 - t2;
  }
  timing[0] = t_ik; timing[1] = t_phys; timing[2] = t_col;
  return 0;
}
