/* The three softmax heads' cross-entropies, their gradient and the epoch counts, for one batch, in one call.
 *
 * The torch implementation of the same (src/models/fused.py, `_softmax_ce_torch`) takes ~30 small ops; right
 * after the LSTM's kernels each costs ~10 µs of dispatch at batch 4, whatever its size (docs/performance.md).
 * This loop does their work in a few µs. Built by src/models/native/__init__.py with the system C compiler.
 *
 * z [n, 3, k]: the logits of (action, x, y), a head's missing entries -inf; labels [n, 3], -1: none; rows are
 * time-major (row = t * batch + b). loss_w [3]: the weights of the heads' loss sums, before the division by
 * their numbers of labels. Writes *loss; dz [n, 3, k] = d loss / d z (skipped if NULL); adds this batch's
 * counts to counts [9] (skipped if NULL), in the order of COUNT_KEYS (src/models/metrics.py).
 * seq_bad [batch]: scratch.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

void swap_softmax_ce(const float *z, int64_t n, int64_t k, const int64_t *labels, const float *loss_w,
                     int64_t batch, float *loss, float *dz, double *counts, unsigned char *seq_bad) {
    double sums[3] = {0.0, 0.0, 0.0};
    int64_t n_valid[3] = {0, 0, 0}, ok_count[3] = {0, 0, 0}, both_ok = 0;
    memset(seq_bad, 0, (size_t)batch);
    for (int64_t r = 0; r < n; r++) {
        int ok[3];
        for (int j = 0; j < 3; j++) {
            const float *zr = z + (r * 3 + j) * k;
            int64_t label = labels[r * 3 + j], arg = 0;
            float m = zr[0];
            for (int64_t i = 1; i < k; i++)
                if (zr[i] > m) m = zr[i], arg = i;
            float s = 0.0f;
            float *dr = dz ? dz + (r * 3 + j) * k : 0;
            for (int64_t i = 0; i < k; i++) {
                float e = expf(zr[i] - m);
                s += e;
                if (dr) dr[i] = e;
            }
            ok[j] = label >= 0 && arg == label;
            if (label < 0) {
                if (dr) memset(dr, 0, (size_t)k * sizeof(float));
                continue;
            }
            n_valid[j]++;
            ok_count[j] += ok[j];
            if (!ok[j]) seq_bad[r % batch] = 1;
            sums[j] += (double)(m + logf(s) - zr[label]);
            if (dr) {  /* softmax for now; scaled by the head's coefficient below */
                float inv = 1.0f / s;
                for (int64_t i = 0; i < k; i++) dr[i] *= inv;
                dr[label] -= 1.0f;
            }
        }
        both_ok += ok[1] && ok[2];
    }
    float coef[3];
    double total = 0.0;
    for (int j = 0; j < 3; j++) {
        coef[j] = loss_w[j] / (float)(n_valid[j] > 0 ? n_valid[j] : 1);
        total += sums[j] * coef[j];
    }
    *loss = (float)total;
    if (dz)
        for (int64_t r = 0; r < n; r++)
            for (int j = 0; j < 3; j++) {
                float *dr = dz + (r * 3 + j) * k;
                for (int64_t i = 0; i < k; i++) dr[i] *= coef[j];
            }
    if (counts) {
        int64_t seq_ok = 0;
        for (int64_t b = 0; b < batch; b++) seq_ok += !seq_bad[b];
        counts[0] += (double)n_valid[0];
        counts[1] += (double)ok_count[0];
        counts[2] += (double)n_valid[1];
        counts[3] += (double)(ok_count[1] + ok_count[2]);
        counts[4] += (double)both_ok;
        counts[5] += (double)batch;
        counts[6] += (double)seq_ok;
        counts[7] += sums[0];
        counts[8] += 0.5 * (sums[1] + sums[2]);
    }
}
