#!/usr/bin/env python3
"""Time full NRI training steps (forward, backward, Adam) in PyTorch 2.x on the CPU.

A PyTorch counterpart of `smg bench train-step`: an unsupervised NRI (Kipf et al. 2018) with the
factor-graph MLP encoder and either the recurrent (`rnn`) or the Markovian MLP (`mlp`) decoder,
written after the reference code (ethanfetaya/NRI: modules.py MLP, MLPEncoder, MLPDecoder,
RNNDecoder; utils.py gumbel_softmax, nll_gaussian, kl_categorical_uniform; train.py's training
step). It keeps the reference formulation, including node->edge and edge->node as matmuls with
the one-hot rel_rec / rel_send matrices.

Deviations from the reference (none changes the cost of a step noticeably):
* Action conditioning: node features are 3 state dims + 4 action dims. The decoders' out_fc3
  predicts the state dims only (H -> 3); the residual is added to the input's state dims and the
  known actions of the next frame are concatenated before a prediction is fed back. The loss is
  over the state dims.
* MLP decoder: roll-outs start at frames 0, P, 2P, ... below the last frame (`range(0, T-1, P)`).
  The reference's `inputs[:, 0::P]` also starts one at the last frame when (T-1) % P == 0 (here
  T = 15, P = 14), whose predictions fall outside the window and are discarded; it is skipped.
* The reference's per-batch metrics (edge accuracy, MSE) are not computed; they are not part of
  the training step.

Usage: python nri_step.py --model rnn|mlp --threads 2 --steps 20 --warmup 2 --json
"""

import argparse
import json
import statistics
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


# ---------------------------------------------------------------------------------------------
# utils.py


def my_softmax(input, axis=1):
    # Reference: transpose the axis to the front, softmax over dim 0 (the implicit dim of
    # F.softmax for a 3-D tensor), transpose back.
    trans_input = input.transpose(axis, 0).contiguous()
    soft_max_1d = F.softmax(trans_input, dim=0)
    return soft_max_1d.transpose(axis, 0)


def sample_gumbel(shape, eps=1e-10):
    U = torch.rand(shape).float()
    return -torch.log(eps - torch.log(U + eps))


def gumbel_softmax_sample(logits, tau=1, eps=1e-10):
    gumbel_noise = sample_gumbel(logits.size(), eps=eps)
    y = logits + gumbel_noise
    return my_softmax(y / tau, axis=-1)


def gumbel_softmax(logits, tau=1, hard=False, eps=1e-10):
    y_soft = gumbel_softmax_sample(logits, tau=tau, eps=eps)
    if hard:
        shape = logits.size()
        _, k = y_soft.detach().max(-1)
        y_hard = torch.zeros(*shape).scatter_(-1, k.view(shape[:-1] + (1,)), 1.0)
        return (y_hard - y_soft.detach()) + y_soft
    return y_soft


def kl_categorical_uniform(preds, num_atoms, eps=1e-16):
    kl_div = preds * torch.log(preds + eps)
    return kl_div.sum() / (num_atoms * preds.size(0))


def nll_gaussian(preds, target, variance):
    neg_log_p = (preds - target) ** 2 / (2 * variance)
    return neg_log_p.sum() / (target.size(0) * target.size(1))


def encode_onehot(labels):
    classes = sorted(set(labels))
    classes_dict = {c: np.identity(len(classes))[i, :] for i, c in enumerate(classes)}
    return np.array(list(map(classes_dict.get, labels)), dtype=np.int32)


def relation_matrices(num_atoms):
    """rel_rec, rel_send [E, N] as in the reference train.py (fully connected, no self loops)."""
    off_diag = np.ones([num_atoms, num_atoms]) - np.eye(num_atoms)
    rel_rec = np.array(encode_onehot(np.where(off_diag)[1]), dtype=np.float32)
    rel_send = np.array(encode_onehot(np.where(off_diag)[0]), dtype=np.float32)
    return torch.from_numpy(rel_rec), torch.from_numpy(rel_send)


# ---------------------------------------------------------------------------------------------
# modules.py: encoder


class MLP(nn.Module):
    """Two-layer fully-connected ELU net with batch norm."""

    def __init__(self, n_in, n_hid, n_out, do_prob=0.0):
        super().__init__()
        self.fc1 = nn.Linear(n_in, n_hid)
        self.fc2 = nn.Linear(n_hid, n_out)
        self.bn = nn.BatchNorm1d(n_out)
        self.dropout_prob = do_prob
        self.init_weights()

    def init_weights(self):
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_normal_(m.weight.data)
                m.bias.data.fill_(0.1)
            elif isinstance(m, nn.BatchNorm1d):
                m.weight.data.fill_(1)
                m.bias.data.zero_()

    def batch_norm(self, inputs):
        x = inputs.view(inputs.size(0) * inputs.size(1), -1)
        x = self.bn(x)
        return x.view(inputs.size(0), inputs.size(1), -1)

    def forward(self, inputs):
        x = F.elu(self.fc1(inputs))
        x = F.dropout(x, self.dropout_prob, training=self.training)
        x = F.elu(self.fc2(x))
        return self.batch_norm(x)


class MLPEncoder(nn.Module):
    def __init__(self, n_in, n_hid, n_out, do_prob=0.0, factor=True):
        super().__init__()
        self.factor = factor
        self.mlp1 = MLP(n_in, n_hid, n_hid, do_prob)
        self.mlp2 = MLP(n_hid * 2, n_hid, n_hid, do_prob)
        self.mlp3 = MLP(n_hid, n_hid, n_hid, do_prob)
        if self.factor:
            self.mlp4 = MLP(n_hid * 3, n_hid, n_hid, do_prob)
        else:
            self.mlp4 = MLP(n_hid * 2, n_hid, n_hid, do_prob)
        self.fc_out = nn.Linear(n_hid, n_out)
        self.init_weights()

    def init_weights(self):
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_normal_(m.weight.data)
                m.bias.data.fill_(0.1)

    def edge2node(self, x, rel_rec, rel_send):
        incoming = torch.matmul(rel_rec.t(), x)
        return incoming / incoming.size(1)

    def node2edge(self, x, rel_rec, rel_send):
        receivers = torch.matmul(rel_rec, x)
        senders = torch.matmul(rel_send, x)
        return torch.cat([receivers, senders], dim=2)

    def forward(self, inputs, rel_rec, rel_send):
        # [B, N, T, D] -> [B, N, T*D]
        x = inputs.view(inputs.size(0), inputs.size(1), -1)
        x = self.mlp1(x)
        x = self.node2edge(x, rel_rec, rel_send)
        x = self.mlp2(x)
        x_skip = x
        if self.factor:
            x = self.edge2node(x, rel_rec, rel_send)
            x = self.mlp3(x)
            x = self.node2edge(x, rel_rec, rel_send)
            x = torch.cat((x, x_skip), dim=2)
            x = self.mlp4(x)
        else:
            x = self.mlp3(x)
            x = torch.cat((x, x_skip), dim=2)
            x = self.mlp4(x)
        return self.fc_out(x)


# ---------------------------------------------------------------------------------------------
# modules.py: decoders (out_fc3 -> n_out state dims; known actions re-attached)


class MLPDecoder(nn.Module):
    """MLP decoder module."""

    def __init__(self, n_in_node, edge_types, msg_hid, msg_out, n_hid, do_prob=0.0,
                 skip_first=False, n_out=None):
        super().__init__()
        self.n_out = n_in_node if n_out is None else n_out
        self.msg_fc1 = nn.ModuleList(
            [nn.Linear(2 * n_in_node, msg_hid) for _ in range(edge_types)])
        self.msg_fc2 = nn.ModuleList(
            [nn.Linear(msg_hid, msg_out) for _ in range(edge_types)])
        self.msg_out_shape = msg_out
        self.skip_first_edge_type = skip_first
        self.out_fc1 = nn.Linear(n_in_node + msg_out, n_hid)
        self.out_fc2 = nn.Linear(n_hid, n_hid)
        self.out_fc3 = nn.Linear(n_hid, self.n_out)
        self.dropout_prob = do_prob

    def single_step_forward(self, single_timestep_inputs, rel_rec, rel_send,
                            single_timestep_rel_type):
        # inputs [B, S, N, D]; rel_type [B, S, E, K]
        receivers = torch.matmul(rel_rec, single_timestep_inputs)
        senders = torch.matmul(rel_send, single_timestep_inputs)
        pre_msg = torch.cat([receivers, senders], dim=-1)

        all_msgs = torch.zeros(pre_msg.size(0), pre_msg.size(1), pre_msg.size(2),
                               self.msg_out_shape)
        start_idx = 1 if self.skip_first_edge_type else 0
        for i in range(start_idx, len(self.msg_fc2)):
            msg = F.relu(self.msg_fc1[i](pre_msg))
            msg = F.dropout(msg, p=self.dropout_prob)
            msg = F.relu(self.msg_fc2[i](msg))
            msg = msg * single_timestep_rel_type[:, :, :, i:i + 1]
            all_msgs += msg

        # Aggregate all msgs to receiver
        agg_msgs = all_msgs.transpose(-2, -1).matmul(rel_rec).transpose(-2, -1)
        agg_msgs = agg_msgs.contiguous()

        aug_inputs = torch.cat([single_timestep_inputs, agg_msgs], dim=-1)
        pred = F.dropout(F.relu(self.out_fc1(aug_inputs)), p=self.dropout_prob)
        pred = F.dropout(F.relu(self.out_fc2(pred)), p=self.dropout_prob)
        pred = self.out_fc3(pred)
        # Residual on the state dims.
        return single_timestep_inputs[..., :self.n_out] + pred

    def forward(self, inputs, rel_type, rel_rec, rel_send, pred_steps=1):
        inputs = inputs.transpose(1, 2).contiguous()  # [B, T, N, D]
        time_steps = inputs.size(1)
        assert pred_steps <= time_steps
        # Roll-out starts (see the module docstring for the one deviation).
        starts = list(range(0, time_steps - 1, pred_steps))
        sizes = [rel_type.size(0), len(starts), rel_type.size(1), rel_type.size(2)]
        curr_rel_type = rel_type.unsqueeze(1).expand(sizes)

        last_pred = inputs[:, starts, :, :]
        preds = []
        for step in range(0, pred_steps):
            state = self.single_step_forward(last_pred, rel_rec, rel_send, curr_rel_type)
            preds.append(state)
            if step + 1 < pred_steps:
                if self.n_out < inputs.size(-1):
                    # Known actions of the frame each prediction stands for.
                    frames = [min(s + step + 1, time_steps - 1) for s in starts]
                    last_pred = torch.cat([state, inputs[:, frames, :, self.n_out:]], dim=-1)
                else:
                    last_pred = state

        sizes = [preds[0].size(0), preds[0].size(1) * pred_steps, preds[0].size(2),
                 preds[0].size(3)]
        output = torch.zeros(sizes)
        # Re-assemble correct timeline
        for i in range(len(preds)):
            output[:, i::pred_steps, :, :] = preds[i]
        pred_all = output[:, :(inputs.size(1) - 1), :, :]
        return pred_all.transpose(1, 2).contiguous()


class RNNDecoder(nn.Module):
    """Recurrent decoder module."""

    def __init__(self, n_in_node, edge_types, n_hid, do_prob=0.0, skip_first=False,
                 n_out=None):
        super().__init__()
        self.n_out = n_in_node if n_out is None else n_out
        self.msg_fc1 = nn.ModuleList([nn.Linear(2 * n_hid, n_hid) for _ in range(edge_types)])
        self.msg_fc2 = nn.ModuleList([nn.Linear(n_hid, n_hid) for _ in range(edge_types)])
        self.msg_out_shape = n_hid
        self.skip_first_edge_type = skip_first

        self.hidden_r = nn.Linear(n_hid, n_hid, bias=False)
        self.hidden_i = nn.Linear(n_hid, n_hid, bias=False)
        self.hidden_h = nn.Linear(n_hid, n_hid, bias=False)

        self.input_r = nn.Linear(n_in_node, n_hid, bias=True)
        self.input_i = nn.Linear(n_in_node, n_hid, bias=True)
        self.input_n = nn.Linear(n_in_node, n_hid, bias=True)

        self.out_fc1 = nn.Linear(n_hid, n_hid)
        self.out_fc2 = nn.Linear(n_hid, n_hid)
        self.out_fc3 = nn.Linear(n_hid, self.n_out)
        self.dropout_prob = do_prob

    def single_step_forward(self, inputs, rel_rec, rel_send, rel_type, hidden):
        # node2edge on the hidden states
        receivers = torch.matmul(rel_rec, hidden)
        senders = torch.matmul(rel_send, hidden)
        pre_msg = torch.cat([receivers, senders], dim=-1)

        all_msgs = torch.zeros(pre_msg.size(0), pre_msg.size(1), self.msg_out_shape)
        if self.skip_first_edge_type:
            start_idx = 1
            norm = float(len(self.msg_fc2)) - 1.0
        else:
            start_idx = 0
            norm = float(len(self.msg_fc2))
        for i in range(start_idx, len(self.msg_fc2)):
            msg = torch.tanh(self.msg_fc1[i](pre_msg))
            msg = F.dropout(msg, p=self.dropout_prob)
            msg = torch.tanh(self.msg_fc2[i](msg))
            msg = msg * rel_type[:, :, i:i + 1]
            all_msgs += msg / norm

        agg_msgs = all_msgs.transpose(-2, -1).matmul(rel_rec).transpose(-2, -1)
        agg_msgs = agg_msgs.contiguous() / inputs.size(2)  # reference: divides by D

        # GRU-style gated aggregation
        r = torch.sigmoid(self.input_r(inputs) + self.hidden_r(agg_msgs))
        i = torch.sigmoid(self.input_i(inputs) + self.hidden_i(agg_msgs))
        n = torch.tanh(self.input_n(inputs) + r * self.hidden_h(agg_msgs))
        hidden = (1 - i) * n + i * hidden

        pred = F.dropout(F.relu(self.out_fc1(hidden)), p=self.dropout_prob)
        pred = F.dropout(F.relu(self.out_fc2(pred)), p=self.dropout_prob)
        pred = self.out_fc3(pred)
        # Residual on the state dims.
        pred = inputs[..., :self.n_out] + pred
        return pred, hidden

    def forward(self, data, rel_type, rel_rec, rel_send, pred_steps=1, burn_in=False,
                burn_in_steps=1):
        inputs = data.transpose(1, 2).contiguous()  # [B, T, N, D]
        time_steps = inputs.size(1)
        hidden = torch.zeros(inputs.size(0), inputs.size(2), self.msg_out_shape)

        def fed_back(step):
            prev = pred_all[step - 1]
            if self.n_out < inputs.size(-1):
                # Re-attach the known actions of frame `step` (the frame prev predicts).
                return torch.cat([prev, inputs[:, step, :, self.n_out:]], dim=-1)
            return prev

        pred_all = []
        for step in range(0, inputs.size(1) - 1):
            if burn_in:
                if step <= burn_in_steps:
                    ins = inputs[:, step, :, :]
                else:
                    ins = fed_back(step)
            else:
                assert pred_steps <= time_steps
                if not step % pred_steps:
                    ins = inputs[:, step, :, :]
                else:
                    ins = fed_back(step)
            pred, hidden = self.single_step_forward(ins, rel_rec, rel_send, rel_type, hidden)
            pred_all.append(pred)

        preds = torch.stack(pred_all, dim=1)
        return preds.transpose(1, 2).contiguous()


# ---------------------------------------------------------------------------------------------
# benchmark


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", choices=["rnn", "mlp"], default="rnn", help="decoder kind")
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    p.add_argument("--steps", type=int, default=20, help="timed steps")
    p.add_argument("--warmup", type=int, default=2, help="untimed steps before timing")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--nodes", type=int, default=12)
    p.add_argument("--enc-frames", type=int, default=50)
    p.add_argument("--dec-frames", type=int, default=15)
    p.add_argument("--hidden", type=int, default=256, help="encoder and decoder hidden size")
    p.add_argument("--edge-types", type=int, default=2)
    p.add_argument("--state-dims", type=int, default=3)
    p.add_argument("--action-dims", type=int, default=4)
    p.add_argument("--burn-in-steps", type=int, default=5,
                   help="rnn: ground truth is fed for steps 0..burn_in_steps (inclusive, as "
                        "the reference); default 5 = timesteps 15 - prediction_steps 10")
    p.add_argument("--pred-steps", type=int, default=None,
                   help="mlp: roll-out length (default dec_frames - 1)")
    p.add_argument("--tau", type=float, default=0.5)
    p.add_argument("--var", type=float, default=5e-5)
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--seed", type=int, default=42)
    p.add_argument("--params-only", action="store_true",
                   help="build the model, report the parameter count, run no step")
    return p.parse_args(argv)


def build(args):
    d = args.state_dims + args.action_dims
    encoder = MLPEncoder(args.enc_frames * d, args.hidden, args.edge_types, do_prob=0.0,
                         factor=True)
    if args.model == "rnn":
        decoder = RNNDecoder(n_in_node=d, edge_types=args.edge_types, n_hid=args.hidden,
                             do_prob=0.0, skip_first=False, n_out=args.state_dims)
    else:
        decoder = MLPDecoder(n_in_node=d, edge_types=args.edge_types, msg_hid=args.hidden,
                             msg_out=args.hidden, n_hid=args.hidden, do_prob=0.0,
                             skip_first=False, n_out=args.state_dims)
    return encoder, decoder


def count_params(*modules):
    return sum(p.numel() for m in modules for p in m.parameters() if p.requires_grad)


def main(argv=None):
    args = parse_args(argv)
    # Before any parallel work: interop threads can only be set once, up front.
    torch.set_num_interop_threads(1)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)

    encoder, decoder = build(args)
    params = count_params(encoder, decoder)
    if args.params_only:
        out = {"model": args.model, "params": params, "encoder_params": count_params(encoder),
               "decoder_params": count_params(decoder), "torch_version": torch.__version__}
        print(json.dumps(out) if args.json else out)
        return 0

    d = args.state_dims + args.action_dims
    n = args.nodes
    rel_rec, rel_send = relation_matrices(n)
    # Random data in the normalised range [-1, 1]: [B, N, T, D].
    data_enc = torch.rand(args.batch, n, args.enc_frames, d) * 2 - 1
    data_dec = torch.rand(args.batch, n, args.dec_frames, d) * 2 - 1
    target = data_dec[:, :, 1:, :args.state_dims]
    pred_steps = args.pred_steps if args.pred_steps is not None else args.dec_frames - 1

    optimizer = torch.optim.Adam(list(encoder.parameters()) + list(decoder.parameters()),
                                 lr=args.lr)
    encoder.train()
    decoder.train()

    def step():
        optimizer.zero_grad()
        logits = encoder(data_enc, rel_rec, rel_send)
        edges = gumbel_softmax(logits, tau=args.tau, hard=False)
        prob = my_softmax(logits, -1)
        if args.model == "rnn":
            output = decoder(data_dec, edges, rel_rec, rel_send, 100, burn_in=True,
                             burn_in_steps=args.burn_in_steps)
        else:
            output = decoder(data_dec, edges, rel_rec, rel_send, pred_steps)
        loss_nll = nll_gaussian(output, target, args.var)
        loss_kl = kl_categorical_uniform(prob, n)
        loss = loss_nll + loss_kl
        loss.backward()
        optimizer.step()
        return loss.item()

    for _ in range(args.warmup):
        step()
    times_ms = []
    loss = float("nan")
    for _ in range(args.steps):
        t0 = time.perf_counter()
        loss = step()
        times_ms.append((time.perf_counter() - t0) * 1e3)
    if not np.isfinite(loss):
        print(f"warning: non-finite loss {loss}", file=sys.stderr)

    result = {
        "model": args.model,
        "threads": args.threads,
        "median_ms": statistics.median(times_ms) if times_ms else float("nan"),
        "min_ms": min(times_ms) if times_ms else float("nan"),
        "torch_version": torch.__version__,
        "params": params,
    }
    if args.json:
        print(json.dumps(result))
    else:
        cfg = (f"batch={args.batch} nodes={n} enc_frames={args.enc_frames} "
               f"dec_frames={args.dec_frames} hidden={args.hidden} K={args.edge_types} "
               f"D={args.state_dims}+{args.action_dims}")
        print(f"nri-{args.model} ({cfg}), torch {torch.__version__}, "
              f"{torch.get_num_threads()} threads, {params} params")
        print(f"{args.steps} steps after {args.warmup} warm-up: median {result['median_ms']:.1f} ms, "
              f"min {result['min_ms']:.1f} ms, last loss {loss:.4g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
