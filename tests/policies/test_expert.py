"""The action expert: adaLN-Zero blocks start as the identity and learn from the flow time and the context."""

import torch

from flywheel.policies.expert import ActionExpert, ExpertBlock


def test_a_fresh_block_is_the_identity_and_its_gates_receive_gradient():
    torch.manual_seed(0)
    block = ExpertBlock(16, 4)
    tokens, context, condition = torch.randn(2, 5, 16), torch.randn(2, 3, 16), torch.randn(2, 16)
    out = block(tokens, context, condition)
    assert torch.equal(out, tokens)
    out.pow(2).sum().backward()
    assert block.modulation.weight.grad.abs().sum() > 0


def test_the_expert_depends_on_time_and_context_once_trained_a_step():
    torch.manual_seed(0)
    expert = ActionExpert(16, 4, 2)
    tokens, context = torch.randn(2, 5, 16), torch.randn(2, 3, 16)
    optimizer = torch.optim.SGD(expert.parameters(), lr=0.1)
    loss = (expert(tokens, context, torch.randn(2, 16)) - torch.randn(2, 5, 16)).pow(2).mean()
    loss.backward()
    optimizer.step()
    with torch.no_grad():
        base = expert(tokens, context, torch.zeros(2, 16))
        assert base.shape == (2, 5, 16)
        assert not torch.allclose(base, expert(tokens, context, torch.ones(2, 16)))
        assert not torch.allclose(base, expert(tokens, context + 1.0, torch.zeros(2, 16)))
