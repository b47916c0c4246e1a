"""The C + 2 PointNets of the baseline, in two forms that compute the same function.

Per PointNet n (each mask, background, the whole cloud), each point's input is
``[xyz - mean_n, rgb, mean_n, state]``; a per-point MLP (in -> H -> H, ReLU between) is pooled
over the PointNet's points (max over the first H/2 channels, mean over the last H/2), then an
MLP (H -> E -> E) makes the PointNet's token.

``masked``: the baseline's formulation: every PointNet runs on every point and masks the pooling:
(C + 2) x P point evaluations per sample.

``efficient``: the masks and the background partition the cloud, so each point goes through its
own group's PointNet and the whole-cloud one only: 2 x P point evaluations. The first layer is
split into a per-point part (on xyz, rgb: 6 inputs) and a per-(sample, PointNet) part (the mean
and the state), computed once per group instead of once per point. Points are sorted by
(member, group, sample) so that each group's points form one contiguous block for one matmul,
and pooling is a segment reduction.
"""

from __future__ import annotations

import torch
from torch import nn

from bagbc.model.layers import StackedLinear
from bagbc.sim.groups import PAD



class GroupedPointNets(nn.Module):
    def __init__(self, num_groups: int, state_in: int, hidden: int, embed: int, gens):
        super().__init__()
        self.C = num_groups
        self.NP = num_groups + 2  # masks 0..C-1, background C, whole cloud C+1
        d_in = 9 + state_in
        self.l1 = StackedLinear(d_in, hidden, gens, groups=(self.NP,))
        self.l2 = StackedLinear(hidden, hidden, gens, groups=(self.NP,))
        self.g1 = StackedLinear(hidden, embed, gens, groups=(self.NP,))
        self.g2 = StackedLinear(embed, embed, gens, groups=(self.NP,))
        self.hidden = hidden

    # -- shared pieces ------------------------------------------------------------------------
    def _group_stats(self, xyz, group):
        """counts (M,B,NP) and means (M,B,NP,3) of every PointNet's points."""
        K = self.C + 1
        g = group.long().clamp(max=K)  # PAD -> K (an extra, ignored slot)
        onehot = nn.functional.one_hot(g, K + 1)[..., :K].to(xyz.dtype)  # (M,B,P,K)
        valid = (group != PAD).to(xyz.dtype)
        counts = torch.cat([onehot.sum(2), valid.sum(2, keepdim=True)], -1)  # (M,B,NP)
        sums = torch.cat([torch.einsum("mbpk,mbpc->mbkc", onehot, xyz),
                          (xyz * valid.unsqueeze(-1)).sum(2, keepdim=True)], 2)
        means = sums / counts.clamp(min=1).unsqueeze(-1)
        return counts, means

    def _tokens(self, pooled):
        """(M,B,NP,H) pooled features -> (M,B,NP,E) tokens."""
        return self.g2.grouped(torch.relu(self.g1.grouped(pooled)))

    def _mix_pool(self, feats, mask):
        """Masked max (first half) and mean (second half) over points: feats (M,B,P,H), mask (M,B,P)."""
        h = self.hidden // 2
        m = mask.unsqueeze(-1)
        mx = feats[..., :h].masked_fill(~m, float("-inf")).amax(2)
        mx = torch.where(torch.isfinite(mx), mx, torch.zeros_like(mx))
        mean = (feats[..., h:] * m).sum(2) / m.sum(2).clamp(min=1)
        return torch.cat([mx, mean], -1)

    # -- the baseline's formulation -------------------------------------------------------------
    def forward_masked(self, xyz, rgb, group, state):
        M, B, P, _ = xyz.shape
        counts, means = self._group_stats(xyz, group)
        pooled = []
        for n in range(self.NP):
            mask = (group != PAD) if n == self.C + 1 else (group == n)
            mean = means[:, :, n : n + 1]  # (M,B,1,3)
            x = torch.cat([xyz - mean, rgb, mean.expand(-1, -1, P, -1), state.unsqueeze(2).expand(-1, -1, P, -1)], -1)
            h = torch.relu(torch.einsum("mbpi,mio->mbpo", x, self.l1.weight[:, n]) + self.l1.bias[:, n, None, None])
            h = torch.einsum("mbpi,mio->mbpo", h, self.l2.weight[:, n]) + self.l2.bias[:, n, None, None]
            pooled.append(self._mix_pool(h, mask))
        return self._tokens(torch.stack(pooled, 2)), counts > 0

    def _whole(self, x6, wmean, c, w_loc, w2, b2):
        """The whole-cloud PointNet for a chunk of members: x6 (m,B,P,6), wmean (m,B,1,P)."""
        m, B, P, _ = x6.shape
        H = self.hidden
        half = H // 2
        w = w_loc.unsqueeze(1).expand(m, B, 6, H).reshape(m * B, 6, H)
        h = torch.baddbmm(c.reshape(m * B, 1, H), x6.reshape(m * B, P, 6), w).relu_()  # (mB,P,H)
        hmax = torch.bmm(h.view(m, B * P, H), w2[:, :, :half]).view(m, B, P, half)
        mx = hmax.max(2).values + b2[:, None, :half]
        h_mean = torch.bmm(wmean.reshape(m * B, 1, P), h).view(m, B, H)
        mean = torch.baddbmm(b2[:, None, half:], h_mean, w2[:, :, half:])
        return torch.cat([mx, mean], -1)

    # -- the efficient formulation --------------------------------------------------------------
    def forward(self, xyz, rgb, group, state):
        """Inputs carry D = M (each member its own batch) or D = 1 (one batch shared by all
        members, as at inference): then each group's points go through all members at once."""
        W1, W2, b2 = self.l1.weight, self.l2.weight, self.l2.bias  # W1 (M, NP, 9+S, H)
        M = W1.shape[0]
        counts, means = self._group_stats(xyz, group)
        w_loc = W1[:, :, :6]  # applies to [xyz, rgb]
        w_mean = W1[:, :, 6:9] - W1[:, :, :3]  # (xyz - mean) . Wx + mean . Wm
        w_state = W1[:, :, 9:]
        # per-(member, sample, PointNet) part of the first layer
        c = (torch.einsum("mbnc,mnch->mbnh", means.expand(M, -1, -1, -1), w_mean)
             + torch.einsum("mbs,mnsh->mbnh", state.expand(M, -1, -1), w_state)
             + self.l1.bias.unsqueeze(1))  # (M,B,NP,H)
        x6 = torch.cat([xyz, rgb], -1)  # (D,B,P,6)
        # The second layer is linear before pooling: its mean half is applied to the mean of the
        # first layer's output (one row per group), so only the max half runs per point.
        whole = self._whole_cloud(x6, group, c, w_loc, W2, b2)
        part = self._per_group(x6, group, c, w_loc, W2, b2)
        tokens = self._tokens(torch.cat([part, whole.unsqueeze(2)], 2))
        return tokens, (counts > 0).expand(M, -1, -1)

    def _whole_cloud(self, x6, group, c, w_loc, W2, b2):
        """The whole cloud's PointNet (M,B,H): dense over every point, a chunk of members at a time
        (on a CPU, tensors of one member's size stay in cache; on a GPU all members go at once)."""
        D, B, P, _ = x6.shape
        M, n, H = w_loc.shape[0], self.C + 1, self.hidden
        valid = group != PAD
        # padding points duplicate a valid point of their sample: the max ignores duplicates
        first = valid.to(torch.uint8).argmax(2, keepdim=True)  # (D,B,1)
        src = torch.where(valid, torch.arange(P, device=x6.device).view(1, 1, P), first)
        x6w = x6.gather(2, src.unsqueeze(-1).expand(-1, -1, -1, 6)).expand(M, -1, -1, -1)
        wmean = (valid.to(x6.dtype) / valid.sum(2, keepdim=True).clamp(min=1)).unsqueeze(2).expand(M, -1, -1, -1)
        chunk = M if x6.is_cuda else max(1, (8 << 20) // max(1, B * P * H))
        # split (not slice) the weights: split's backward concatenates the chunks' grads once
        parts = [t.split(chunk, 0) for t in (x6w, wmean, c[:, :, n], w_loc[:, n], W2[:, n], b2[:, n])]
        return torch.cat([self._whole(*args) for args in zip(*parts)])

    def _per_group(self, x6, group, c, w_loc, W2, b2):
        """Each group's PointNet (M,B,K,H) on its own points only: the points sorted by (data row,
        group, sample) into one block per (row, group), each block one batched matmul."""
        D, B, _, _ = x6.shape
        M, K, NP, H = w_loc.shape[0], self.C + 1, self.NP, self.hidden
        half, dev, shared = H // 2, x6.device, D == 1 and M > 1
        g = group.long()
        d_idx = torch.arange(D, device=dev).view(D, 1, 1)
        b_idx = torch.arange(B, device=dev).view(1, B, 1)
        key = torch.where(g < K, (d_idx * K + g) * B + b_idx, torch.full_like(g, D * K * B)).reshape(-1)
        order = torch.argsort(key, stable=True)
        seg_len = torch.bincount(key, minlength=D * K * B + 1)[: D * K * B]  # per (d, k, b)
        seg_len_list = seg_len.view(D * K, B).tolist()  # one host sync for the whole loop
        x_sorted = x6.reshape(-1, 6).index_select(0, order)
        n_valid = int(sum(map(sum, seg_len_list)))
        row_key = key.index_select(0, order)[:n_valid]
        row_pos = torch.arange(n_valid, device=dev) - (torch.cumsum(seg_len, 0) - seg_len).index_select(0, row_key)
        if shared:  # every block runs all members: weights per group, members batched
            blocks_w = [(w_loc[:, k], W2[:, k], b2[:, k]) for k in range(K)]
        else:  # one member per block. Separate tensors: unbind's backward stacks their grads once,
            # where indexing W[m, k] in the loop would allocate a full-size zero grad each time.
            w_loc_e = w_loc.reshape(M * NP, 6, H).unbind(0)
            w2_e = W2.reshape(M * NP, H, H).unbind(0)
            b2_e = b2.reshape(M * NP, H).unbind(0)
        c_blk = c[:, :, :K]  # (M,B,K,H)
        pooled, start, mb = [], 0, M if shared else 1
        for e in range(D * K):
            d, k = divmod(e, K)
            lengths = seg_len_list[e]
            n_e = sum(lengths)
            if n_e == 0:
                pooled.append(torch.zeros(mb, B, H, dtype=x6.dtype, device=dev))
                continue
            rows = slice(start, start + n_e)
            start += n_e
            sample = row_key[rows] - e * B
            if shared:
                (wl, w2, bb), cb = blocks_w[k], c_blk[:, :, k]  # (M,B,H)
            else:
                p = d * NP + k
                wl, w2, bb = w_loc_e[p].unsqueeze(0), w2_e[p].unsqueeze(0), b2_e[p].unsqueeze(0)
                cb = c_blk[d : d + 1, :, k]
            xs = x_sorted[rows].unsqueeze(0).expand(mb, -1, -1)
            h = torch.baddbmm(cb.index_select(1, sample), xs, wl).relu_()  # (mb, n_e, H)
            # max half: pad each sample's rows to the block's longest, then a dense max
            L = max(lengths)
            hmax = torch.bmm(h, w2[:, :, :half])
            buf = hmax.new_full((mb, B * L, half), float("-inf")).index_copy(1, sample * L + row_pos[rows], hmax)
            mx = buf.view(mb, B, L, half).amax(2)
            # mean half: the second layer applied to the per-sample mean of the first
            cnt = torch.tensor(lengths, dtype=h.dtype, device=dev).view(1, B, 1)
            h_mean = h.new_zeros(mb, B, H).index_add(1, sample, h) / cnt.clamp(min=1)
            mean = torch.baddbmm(bb[:, None, half:], h_mean, w2[:, :, half:])
            pooled.append(torch.where(cnt > 0, torch.cat([mx + bb[:, None, :half], mean], 2), 0.0))
        if shared:
            return torch.stack(pooled, 2)  # (M,B,K,H)
        return torch.cat(pooled).view(M, K, B, H).permute(0, 2, 1, 3)  # (M,B,K,H)
