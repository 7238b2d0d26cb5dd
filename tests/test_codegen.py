"""The committed generated network step is what common/codegen.py produces now."""
from common.model import codegen


def test_generated_step_is_current():
    assert codegen.TARGET.read_text() == codegen.generate(), "run `python -m common.model.codegen`"


def test_layout_puts_the_genome_in_order():
    assert codegen.B1_0 - codegen.W1_0 == 144 and codegen.W2_0 - codegen.B1_0 == 12
    assert codegen.ETA0 + 9 - codegen.GENOME0 == 360


def test_the_step_writes_no_gene_past_the_plastic_ones():
    """The kernel copies only genes 0..PLASTIC-1 into a lane whose last episode was of the same
    genome: that is exact only if the step never writes a gene past them."""
    import numpy as np

    from common.model import _step
    from common.model.kernel import PLASTIC

    rng = np.random.default_rng(3)
    st = rng.uniform(-2, 2, _step.ROWS * _step.LANES)
    st[_step.CODE0 * _step.LANES:(_step.CODE0 + 1) * _step.LANES] = rng.integers(0, 512, _step.LANES)
    before = st.copy()
    _step.lanes_step.py_func(st, _step.LANES, 1.0, 0.3)
    rows = np.flatnonzero((st != before).reshape(_step.ROWS, _step.LANES).any(axis=1))
    genes = rows[(rows >= _step.GENOME0) & (rows < _step.GENOME0 + 360)] - _step.GENOME0
    assert genes.size > 0 and genes.max() < PLASTIC
