//! A sealed table as DataFusion sees it: exactly the segment files that the dataset's
//! manifests name (never a folder listing, so a file being written or left by a
//! crashed job is never read), with the Hive partition values `site`, `date`,
//! `camera` taken from the manifest. A filter on partition columns prunes whole
//! files before any is opened; other filters prune row groups by statistics.

use std::sync::Arc;

use arrow::array::{Array, AsArray, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, FieldRef, Schema, SchemaRef};
use async_trait::async_trait;
use crosswatch_schema::layout;
use crosswatch_store::ManifestFile;
use datafusion::catalog::Session;
use datafusion::common::{DFSchema, ScalarValue};
use datafusion::datasource::listing::PartitionedFile;
use datafusion::datasource::physical_plan::{FileGroup, FileScanConfigBuilder, ParquetSource};
use datafusion::datasource::source::DataSourceExec;
use datafusion::datasource::table_schema::TableSchema;
use datafusion::datasource::{TableProvider, TableType};
use datafusion::execution::object_store::ObjectStoreUrl;
use datafusion::logical_expr::ColumnarValue;
use datafusion::logical_expr::utils::conjunction;
use datafusion::logical_expr::{Expr, TableProviderFilterPushDown};
use datafusion::physical_plan::{ExecutionPlan, empty::EmptyExec};

/// One listed segment: its object path, size and partition values.
#[derive(Debug, Clone)]
pub struct ListedFile {
    pub object_path: String,
    pub bytes: u64,
    /// In the order of [`layout::PARTITION_COLUMNS`].
    pub partition_values: [String; 3],
}

impl ListedFile {
    pub fn new(object_path: String, file: &ManifestFile) -> Self {
        ListedFile {
            object_path,
            bytes: file.bytes,
            partition_values: [file.site.clone(), file.date.clone(), file.camera.clone()],
        }
    }
}

/// The files of one sealed table.
#[derive(Debug)]
pub struct ManifestTable {
    object_store_url: ObjectStoreUrl,
    /// Columns read from the files (the sealed schema without the partition columns).
    file_schema: SchemaRef,
    partition_fields: Vec<FieldRef>,
    table_schema: SchemaRef,
    files: Vec<ListedFile>,
}

impl ManifestTable {
    pub fn new(
        object_store_url: ObjectStoreUrl,
        sealed_schema: &SchemaRef,
        files: Vec<ListedFile>,
    ) -> Self {
        let file_schema = Arc::new(Schema::new(
            sealed_schema
                .fields()
                .iter()
                .filter(|f| !layout::PARTITION_COLUMNS.contains(&f.name().as_str()))
                .cloned()
                .collect::<Vec<_>>(),
        ));
        let partition_fields: Vec<FieldRef> = layout::PARTITION_COLUMNS
            .iter()
            .map(|c| Arc::new(Field::new(*c, DataType::Utf8, false)))
            .collect();
        let table_schema = Arc::new(Schema::new(
            file_schema
                .fields()
                .iter()
                .cloned()
                .chain(partition_fields.iter().cloned())
                .collect::<Vec<_>>(),
        ));
        ManifestTable {
            object_store_url,
            file_schema,
            partition_fields,
            table_schema,
            files,
        }
    }

    fn is_partition_filter(expr: &Expr) -> bool {
        let cols = expr.column_refs();
        !cols.is_empty()
            && cols
                .iter()
                .all(|c| layout::PARTITION_COLUMNS.contains(&c.name.as_str()))
    }
}

#[async_trait]
impl TableProvider for ManifestTable {
    fn schema(&self) -> SchemaRef {
        self.table_schema.clone()
    }

    fn table_type(&self) -> TableType {
        TableType::Base
    }

    fn supports_filters_pushdown(
        &self,
        filters: &[&Expr],
    ) -> datafusion::common::Result<Vec<TableProviderFilterPushDown>> {
        // Files are pruned exactly, but DataFusion re-checks every filter above the
        // scan: correct whatever a filter mixes.
        Ok(vec![TableProviderFilterPushDown::Inexact; filters.len()])
    }

    async fn scan(
        &self,
        state: &dyn Session,
        projection: Option<&[usize]>,
        filters: &[Expr],
        limit: Option<usize>,
    ) -> datafusion::common::Result<Arc<dyn ExecutionPlan>> {
        let partition_schema = Arc::new(Schema::new(self.partition_fields.clone()));
        let partition_df = DFSchema::try_from(partition_schema.clone())?;
        let (partition_filters, data_filters): (Vec<&Expr>, Vec<&Expr>) =
            filters.iter().partition(|f| Self::is_partition_filter(f));
        let pruning = partition_filters
            .iter()
            .map(|f| state.create_physical_expr((*f).clone(), &partition_df))
            .collect::<datafusion::common::Result<Vec<_>>>()?;

        let mut kept = Vec::new();
        for file in &self.files {
            let batch = RecordBatch::try_new(
                partition_schema.clone(),
                file.partition_values
                    .iter()
                    .map(|v| Arc::new(StringArray::from(vec![v.as_str()])) as _)
                    .collect(),
            )?;
            let mut keep = true;
            for p in &pruning {
                keep &= match p.evaluate(&batch)? {
                    ColumnarValue::Array(a) => {
                        let b = a.as_boolean();
                        b.is_valid(0) && b.value(0)
                    }
                    ColumnarValue::Scalar(ScalarValue::Boolean(v)) => v.unwrap_or(false),
                    ColumnarValue::Scalar(_) => true,
                };
            }
            if keep {
                kept.push(
                    PartitionedFile::new(file.object_path.clone(), file.bytes)
                        .with_partition_values(
                            file.partition_values
                                .iter()
                                .map(|v| ScalarValue::Utf8(Some(v.clone())))
                                .collect(),
                        ),
                );
            }
        }
        if kept.is_empty() {
            let schema = match projection {
                Some(p) => Arc::new(self.table_schema.project(p)?),
                None => self.table_schema.clone(),
            };
            return Ok(Arc::new(EmptyExec::new(schema)));
        }

        let table_schema = TableSchema::builder(self.file_schema.clone())
            .with_table_partition_cols(self.partition_fields.clone())
            .build();
        let mut source = ParquetSource::new(table_schema);
        if let Some(predicate) = conjunction(data_filters.into_iter().cloned()) {
            let df = DFSchema::try_from(self.table_schema.clone())?;
            source = source.with_predicate(state.create_physical_expr(predicate, &df)?);
        }
        let groups_n = state.config().target_partitions().max(1).min(kept.len());
        let mut groups: Vec<Vec<PartitionedFile>> = vec![Vec::new(); groups_n];
        for (i, f) in kept.into_iter().enumerate() {
            groups[i % groups_n].push(f);
        }
        let config = FileScanConfigBuilder::new(self.object_store_url.clone(), Arc::new(source))
            .with_file_groups(groups.into_iter().map(FileGroup::new).collect())
            .with_projection_indices(projection.map(<[usize]>::to_vec))?
            .with_limit(limit)
            .build();
        Ok(DataSourceExec::from_data_source(config))
    }
}
