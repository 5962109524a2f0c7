"""One declaration per flow's parameters: a pydantic model, from which the flow's signature (so
its Prefect form and Prefect's validation of a run's parameters) is made.

    class ExportParameters(BaseModel):
        out: str = Field(description="new folder for the LeRobot dataset")
        fps: int = Field(30, gt=0, description="frame rate (Hz)")

    @flow(name="select_and_export")
    @takes(ExportParameters)
    def select_and_export(params: ExportParameters) -> dict: ...

A run from the Prefect UI or a deployment (``--param out=d``), a call ``select_and_export(out="d")``
and the CLI's ``select_and_export(**arguments(ExportParameters(out="d")))`` all reach the body as
one ``ExportParameters``, validated by that model.
"""

from __future__ import annotations

import inspect
from typing import Annotated, Any, Callable, TypeVar

from pydantic import BaseModel, Field

P = TypeVar("P", bound=BaseModel)


def takes(model: type[P]) -> Callable[[Callable[[P], Any]], Callable[..., Any]]:
    """``body(params: model)`` as a function of ``model``'s fields, keyword-only, each with its
    type, bounds, title, description and default."""

    def wrap(body: Callable[[P], Any]) -> Callable[..., Any]:
        params, annotations = [], {}
        for name, f in model.model_fields.items():
            meta = Field(title=f.title, description=f.description, json_schema_extra=f.json_schema_extra)
            annotation = Annotated[(f.annotation, *f.metadata, meta)] if f.metadata else Annotated[f.annotation, meta]
            if f.is_required():
                default = inspect.Parameter.empty
            else:
                default = f.default_factory() if f.default_factory is not None else f.default  # type: ignore[call-arg]
            params.append(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation))
            annotations[name] = annotation
        ret = inspect.signature(body).return_annotation

        def fn(**kwargs: Any) -> Any:
            return body(model(**kwargs))

        fn.__signature__ = inspect.Signature(params, return_annotation=ret)  # type: ignore[attr-defined]
        fn.__annotations__ = {**annotations, "return": ret}
        for attr in ("__name__", "__qualname__", "__doc__", "__module__"):
            setattr(fn, attr, getattr(body, attr))
        fn.model = model  # type: ignore[attr-defined]
        return fn

    return wrap


def arguments(params: BaseModel) -> dict[str, Any]:
    """``params`` as the keyword arguments of a flow made by :func:`takes` (the fields as they are:
    nested models stay models)."""
    return {name: getattr(params, name) for name in type(params).model_fields}
