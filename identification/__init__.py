"""Parameter identification of SMA wire actuators from CSV experiment logs.

Multi-experiment weighted least squares on the CasADi model with exact
Jacobians (RK4 + ``mapaccum`` single shooting with forward sensitivities, or
multiple shooting), a bounded Levenberg–Marquardt on the Gauss–Newton Hessian
JᵀJ, multi-start, Fisher-information uncertainty with identifiability warnings,
profile likelihoods and validation on held-out logs.

Example
-------
>>> from identification import fit, FitSettings
>>> result = fit(["steps.csv", "prbs.csv"], estimate="h0,h2,mu_plus,mu_minus",
...              settings=FitSettings(starts=4))            # doctest: +SKIP
>>> print(result.summary())                                 # doctest: +SKIP
"""

from sma_casadi.data import load_logs

from .fit import fit
from .inputs import FitInputError
from .problem import FitProblem
from .profile import ProfileResult, profile_likelihood
from .result import FitResult
from .settings import FitSettings, default_bounds
from .validation import ValidationResult, validate

__all__ = ["fit", "load_logs", "FitSettings", "FitResult", "FitProblem", "FitInputError",
           "default_bounds", "validate", "ValidationResult", "profile_likelihood",
           "ProfileResult"]
