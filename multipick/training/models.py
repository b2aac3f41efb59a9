"""The policy and value networks: rsl-rl's MLP model with cheaper input handling, and a variant with
one network per role, chosen by the role input."""

from __future__ import annotations

import copy

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP
from tensordict import TensorDict
from torch import nn

from multipick.compiling import compiled
from multipick.training.normalization import FusedNormalization


class MultipickMLPModel(MLPModel):
    """rsl-rl's ``MLPModel`` that reads its input without extra copies, optionally compiled.

    A model fed by one observation group uses that tensor as it is (rsl-rl concatenates even a
    single group, a full copy of every mini-batch), and the normaliser is ``FusedNormalization``.
    After :meth:`compile_network`, batches of the row counts it names (a training run's rollout and
    mini-batches) go through one compiled kernel from the raw observation to the network's output:
    the normalisation, the layers' bias, activation and precision casts fused, forward and backward.
    The outputs, the state dict and the exported policies are those of ``MLPModel``.

    Args: those of rsl-rl's ``MLPModel``, passed on unchanged.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if self.obs_normalization:
            self.obs_normalizer = FusedNormalization(self.obs_dim)
        self._compiled_network, self._compiled_rows = None, frozenset()

    def model_input(self, obs: TensorDict) -> torch.Tensor:
        """The raw observation the model reads ``(N, obs_dim)``: its group, or its groups side by side."""
        if len(self.obs_groups) == 1:
            return obs[self.obs_groups[0]]
        return torch.cat([obs[group] for group in self.obs_groups], dim=-1)

    def latent_of(self, x: torch.Tensor) -> torch.Tensor:
        """The network's input for the raw observation ``x`` ``(N, obs_dim)``: normalised."""
        return self.obs_normalizer(x)

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        """The normalised observation ``(N, obs_dim)``."""
        return self.latent_of(self.model_input(obs))

    # ------------------------------------------------------------------ compiled path
    def compile_network(self, rows: tuple[int, ...]) -> None:
        """Runs batches of exactly ``rows`` rows through a compiled kernel (:func:`compiled`, one
        shape each, compiled on first use); any other batch, such as validation's, stays eager."""
        self._compiled_network = compiled(self._network, next(self.parameters()).device)
        self._compiled_rows = frozenset(int(r) for r in rows)
        if self.obs_normalization:  # the rollout's statistics in one pass too
            self.obs_normalizer.compile_moments()

    def _network(self, x: torch.Tensor) -> torch.Tensor:
        """The network's output for the raw observation ``x`` ``(N, obs_dim)``."""
        return self.mlp(self.latent_of(x))

    def forward(self, obs: TensorDict, masks=None, hidden_state=None, stochastic_output: bool = False) -> torch.Tensor:
        """rsl-rl's ``MLPModel.forward``, through the compiled kernel where it applies."""
        if masks is not None:
            return super().forward(obs, masks, hidden_state, stochastic_output)
        mlp_output = self.network_output(obs)
        if self.distribution is not None:
            if stochastic_output:
                self.distribution.update(mlp_output)
                return self.distribution.sample()
            return self.distribution.deterministic_output(mlp_output)
        return mlp_output

    def network_output(self, obs: TensorDict) -> torch.Tensor:
        """The network's output for a feed-forward batch, through the compiled kernel where it applies.

        The output of an actor (a model with a distribution) is float32 even under the update's
        bfloat16 autocast: its log-probabilities feed the losses, and the Beta's sampler has no
        bfloat16 kernel.
        """
        x = self.model_input(obs)
        compiled = self._compiled_network is not None and x.shape[0] in self._compiled_rows
        mlp_output = self._compiled_network(x) if compiled else self._network(x)
        return mlp_output.float() if self.distribution is not None else mlp_output

    def update_normalization(self, obs: TensorDict) -> None:
        """Learns the normaliser's statistics from a rollout's observations."""
        if self.obs_normalization:
            self.obs_normalizer.update(self.model_input(obs))


class RoleNetworks(nn.Module):
    """One MLP per role; a row's output is its role's network applied to its (normalised) input.

    The input is the normalised observation followed by the raw one-hot role ``(N, D + R)``; the
    one-hot weights the role networks' outputs, so exactly one network answers for each row and
    only that network receives its gradient.

    Args:
        input_dim: Observation length ``D``.
        output_dim: Output length.
        hidden_dims: Hidden layer sizes of each network.
        activation: Activation name, as rsl-rl's ``MLP`` takes it.
        num_roles: Number of roles ``R``.
    """

    def __init__(self, input_dim: int, output_dim: int, hidden_dims, activation: str, num_roles: int):
        super().__init__()
        self.input_dim = input_dim
        self.networks = nn.ModuleList(MLP(input_dim, output_dim, hidden_dims, activation) for _ in range(num_roles))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        obs, role = x[:, : self.input_dim], x[:, self.input_dim :]  # (N, D), (N, R)
        outputs = torch.stack([network(obs) for network in self.networks], dim=1)  # (N, R, *out)
        return (outputs * role.view(role.shape + (1,) * (outputs.dim() - 2))).sum(dim=1)


class PerRoleMLPModel(MultipickMLPModel):
    """``MultipickMLPModel`` with a separate network for each role (independent policies per role).

    The observation normaliser is shared; the role is read from the raw observation's one-hot
    ``role`` block at ``role_columns``.

    Args:
        obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
            distribution_cfg: as rsl-rl's ``MLPModel``.
        role_columns: ``(start, stop)`` of the one-hot role block in the model's input.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims=(256, 256, 256),
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        role_columns: tuple[int, int] = (0, 1),
    ) -> None:
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization, distribution_cfg)
        self.role_columns = (int(role_columns[0]), int(role_columns[1]))
        out_dim = self.distribution.input_dim if self.distribution is not None else output_dim
        num_roles = self.role_columns[1] - self.role_columns[0]
        self.mlp = RoleNetworks(self.obs_dim, out_dim, hidden_dims, activation, num_roles)
        if self.distribution is not None:
            for network in self.mlp.networks:
                self.distribution.init_mlp_weights(network)

    def latent_of(self, x: torch.Tensor) -> torch.Tensor:
        """The normalised observation with the raw one-hot role appended ``(N, D + R)``."""
        start, stop = self.role_columns
        return torch.cat((self.obs_normalizer(x), x[:, start:stop]), dim=-1)

    def as_jit(self) -> nn.Module:
        """A TorchScript-friendly deterministic copy (raw observation in, actions out)."""
        return ExportedRolePolicy(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        """An ONNX-export-friendly deterministic copy (raw observation in, actions out)."""
        return ExportedRolePolicy(self)


class ExportedRolePolicy(nn.Module):
    """The deterministic per-role policy on a plain ``(N, D)`` observation tensor, for export."""

    is_recurrent: bool = False

    def __init__(self, model: PerRoleMLPModel):
        super().__init__()
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.mlp = copy.deepcopy(model.mlp)
        self.role_start, self.role_stop = model.role_columns
        self.input_size = model.obs_dim
        if model.distribution is not None:
            self.deterministic_output = model.distribution.as_deterministic_output_module()
        else:
            self.deterministic_output = nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        latent = torch.cat((self.obs_normalizer(x), x[:, self.role_start : self.role_stop]), dim=-1)
        return self.deterministic_output(self.mlp(latent))

    @torch.jit.export
    def reset(self) -> None:
        """No recurrent state to reset."""

    def get_dummy_inputs(self) -> tuple[torch.Tensor]:
        """An input of the right shape for ONNX tracing."""
        return (torch.zeros(1, self.input_size),)

    @property
    def input_names(self) -> list[str]:
        """ONNX input names."""
        return ["obs"]

    @property
    def output_names(self) -> list[str]:
        """ONNX output names."""
        return ["actions"]
